"""Synthetic scenes: ground truth, determinism, cameras, manual labels, writing and caching."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import mbw.synth.scene as scene_mod
from mbw.errors import ConfigError, InputError
from mbw.io.ground_truth import load_ground_truth
from mbw.skeleton import Skeleton
from mbw.synth import ensure_scene, generate_scene, write_scene

TINY = dict(views=2, frames=20, size=(96, 72))


@pytest.fixture(scope="module")
def scene():
    return generate_scene(**TINY, seed=0)


@pytest.fixture(scope="module")
def long_scene():
    """300 frames, 3 views: ground truth only (nothing is rendered)."""
    return generate_scene(views=3, frames=300, size=(320, 240), seed=2)


def _project(S, K, R, t):
    xc = np.einsum("nvij,npj->nvpi", R, S.astype(np.float64)) + t[:, :, None]
    uvw = np.einsum("vij,nvpj->nvpi", K, xc)
    return uvw[..., :2] / uvw[..., 2:]


def test_shapes_and_ground_truth_is_self_consistent(scene) -> None:
    n, v, p = 20, 2, scene.skeleton.num_joints
    assert scene.W.shape == (n, v, p, 2) and scene.W.dtype == np.float32
    assert scene.S.shape == (n, p, 3)
    assert scene.K.shape == (v, 3, 3) and scene.R.shape == (n, v, 3, 3) and scene.t.shape == (n, v, 3)
    assert scene.visible.shape == (n, v, p) and scene.visible.dtype == bool
    assert np.abs(_project(scene.S, scene.K, scene.R, scene.t) - scene.W).max() < 1e-3
    eye = np.broadcast_to(np.eye(3), scene.R.shape)
    np.testing.assert_allclose(scene.R @ scene.R.transpose(0, 1, 3, 2), eye, atol=1e-9)
    assert np.allclose(np.linalg.det(scene.R), 1.0)
    # joints are in front of every camera
    xc = np.einsum("nvij,npj->nvpi", scene.R, scene.S.astype(np.float64)) + scene.t[:, :, None]
    assert (xc[..., 2] > 1.0).all()


def test_deterministic_by_seed(scene, tmp_path) -> None:
    again = generate_scene(**TINY, seed=0)
    for name in ("W", "S", "K", "R", "t", "visible", "manual_frames", "W_manual", "box"):
        np.testing.assert_array_equal(getattr(scene, name), getattr(again, name), err_msg=name)
    assert scene.render(7, 1).tobytes() == again.render(7, 1).tobytes()
    other = generate_scene(**TINY, seed=1)
    assert np.abs(other.S - scene.S).max() > 0.1
    assert np.abs(other.render(7, 1).astype(int) - scene.render(7, 1)).mean() > 5
    # the animation does not depend on the number of views
    three = generate_scene(views=3, frames=20, size=(96, 72), seed=0)
    np.testing.assert_array_equal(three.S, scene.S)


def test_identical_image_bytes_on_disk(tmp_path) -> None:
    small = dict(views=1, frames=3, size=(48, 32))
    a = write_scene(generate_scene(**small, seed=4), tmp_path / "a")
    b = write_scene(generate_scene(**small, seed=4), tmp_path / "b")
    for k in range(3):
        name = f"images/CAM_1/{k:04d}.jpg"
        assert (a / name).read_bytes() == (b / name).read_bytes()


def test_cameras_are_spread_and_handheld(long_scene) -> None:
    R, t = long_scene.R, long_scene.t
    centers = -np.einsum("nvji,nvj->nvi", R, t)  # (N, V, 3)
    az = np.rad2deg(np.arctan2(centers[..., 1], centers[..., 0]))
    gaps = np.abs((np.diff(az, axis=1) + 180.0) % 360.0 - 180.0)
    assert gaps.min() >= 30.0 and gaps.max() <= 90.0
    # they move: drift over the sequence, shake from frame to frame
    assert np.linalg.norm(centers[-1] - centers[0], axis=-1).min() > 0.01
    rel = np.einsum("nvij,nvkj->nvik", R[1:], R[:-1])
    step = np.rad2deg(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert (step > 0.0).all() and np.median(step) < 2.0
    total = np.einsum("vij,vkj->vik", R[-1], R[0])
    assert (np.rad2deg(np.arccos(np.clip((np.trace(total, axis1=-2, axis2=-1) - 1) / 2, -1, 1))) > 2.0).all()
    # they film the animal: its centroid stays in the picture
    c = long_scene.W.mean(2)
    w, h = long_scene.size
    assert ((c[..., 0] > 0) & (c[..., 0] < w) & (c[..., 1] > 0) & (c[..., 1] < h)).all()
    # perspective: the animal's distance to each camera varies
    depth = np.einsum("nvij,nj->nvi", R, long_scene.S.mean(1).astype(np.float64))[..., 2] + t[..., 2]
    assert (depth.max(0) - depth.min(0) > 0.3).all()


def test_occlusion_visibility_is_plausible(long_scene) -> None:
    vis = long_scene.visible
    frac = vis.mean()
    assert 0.6 < frac < 0.97
    names = long_scene.skeleton.names
    # every leg joint is hidden sometimes (by the body or the other legs) and seen sometimes
    for j, name in enumerate(names):
        if "paw" in name or "shoulder" in name or "hip" in name:
            assert 0.02 < vis[..., j].mean() < 0.99, name


def test_manual_frames(long_scene, scene) -> None:
    m = long_scene.manual_frames
    assert 0.01 <= len(m) / 300 <= 0.02
    assert (np.diff(m) > 0).all() and m.min() >= 0 and m.max() < 300
    assert np.diff(np.concatenate([[0], m, [300]])).max() < 2 * 300 / len(m)  # spread out
    assert len(scene.manual_frames) >= 2
    Wm = long_scene.W_manual
    other = np.setdiff1d(np.arange(300), m)
    assert np.isnan(Wm[other]).all()
    w, h = long_scene.size
    W = long_scene.W[m]
    inside = ((W >= 0) & (W <= [w - 1, h - 1])).all(-1)
    labeled = np.isfinite(Wm[m]).all(-1)
    np.testing.assert_array_equal(labeled, inside)
    # labeled even when occluded, with ~1 px click noise
    assert (labeled & ~long_scene.visible[m]).any()
    err = (Wm[m] - W)[labeled]
    assert 0.6 < err.std() < 1.4 and np.abs(err).max() < 6
    assert long_scene.manual[m].all() and long_scene.manual.sum() == len(m) * 3


def test_bad_parameters_are_refused() -> None:
    for kwargs in (dict(views=0), dict(views=9), dict(frames=1), dict(size=(8, 8)),
                   dict(size="320"), dict(label_fraction=0.0), dict(seed=-1), dict(click_noise_px=-1)):
        with pytest.raises(ConfigError):
            generate_scene(**{**TINY, **kwargs})


def test_write_scene_layout_and_labels(scene, tmp_path) -> None:
    out = write_scene(scene, tmp_path / "scene")
    assert sorted(os.listdir(tmp_path)) == ["scene"]  # no temporary folders left
    for v in (1, 2):
        jpgs = sorted((out / "images" / f"CAM_{v}").iterdir())
        assert [p.name for p in jpgs] == [f"{i:04d}.jpg" for i in range(20)]
    gt = load_ground_truth(out).arrays
    for name in ("W", "S", "K", "R", "t", "visible", "manual_frames"):
        np.testing.assert_array_equal(gt[name], getattr(scene, name), err_msg=name)
    assert Skeleton.load(out / "skeleton.json") == scene.skeleton
    meta = json.loads((out / "scene.json").read_text())
    assert meta["views"] == 2 and meta["manual_frames"] == scene.manual_frames.tolist()
    from mbw.io.zoo import load_zoo

    zoo = load_zoo(out / "annot", skeleton=scene.skeleton)
    assert zoo.view_names == ["CAM_1", "CAM_2"]
    np.testing.assert_array_equal(zoo.W_gt, scene.W_manual)  # NaN rows on unlabeled frames
    unlabeled = np.setdiff1d(np.arange(20), scene.manual_frames)
    assert np.isnan(zoo.W_gt[unlabeled]).all()
    assert np.isfinite(zoo.bbox[scene.manual_frames]).all()
    import cv2

    img = cv2.imread(str(out / "images" / "CAM_2" / "0005.jpg"))[..., ::-1]
    assert img.shape == (72, 96, 3)
    assert np.abs(img.astype(int) - scene.render(5, 1)).mean() < 4  # JPEG quality ~95


def test_write_scene_refuses_foreign_folders_and_replaces_scenes(scene, tmp_path) -> None:
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(InputError, match="not empty"):
        write_scene(scene, foreign)
    assert (foreign / "notes.txt").read_text() == "keep me"
    a_file = tmp_path / "file"
    a_file.write_text("x")
    with pytest.raises(InputError):
        write_scene(scene, a_file)
    small = generate_scene(views=1, frames=3, size=(48, 32), seed=0)
    out = write_scene(small, tmp_path / "s")
    write_scene(small, out)  # a previous scene is replaced
    assert load_ground_truth(out).W.shape[0] == 3
    empty = tmp_path / "empty"
    empty.mkdir()
    write_scene(small, empty)
    assert (empty / "scene.json").exists()


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch) -> None:
    small = generate_scene(views=1, frames=3, size=(48, 32), seed=0)

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(scene_mod, "_write_view_pickle", boom)
    with pytest.raises(RuntimeError):
        write_scene(small, tmp_path / "s")
    assert os.listdir(tmp_path) == []


def test_ensure_scene_caches(tmp_path, monkeypatch) -> None:
    calls = []
    real = scene_mod.generate_scene

    def counting(**kwargs):
        calls.append(kwargs)
        return real(**kwargs)

    monkeypatch.setattr(scene_mod, "generate_scene", counting)
    params = dict(views=2, frames=4, size=(48, 32), seed=3, label_fraction=0.5)
    a = ensure_scene(tmp_path, **params, progress=False)
    stamp = (a / "scene.json").stat().st_mtime_ns
    b = ensure_scene(tmp_path, **params, progress=False)
    assert a == b and len(calls) == 1
    assert (b / "scene.json").stat().st_mtime_ns == stamp
    c = ensure_scene(tmp_path, **{**params, "seed": 4}, progress=False)
    assert c != a and len(calls) == 2
    assert len(load_ground_truth(a).arrays["manual_frames"]) == 2
    # the default cache location follows $MBW_CACHE
    monkeypatch.setenv("MBW_CACHE", str(tmp_path / "env"))
    d = ensure_scene(None, **params, progress=False)
    assert d.parent == tmp_path / "env" and len(calls) == 3


@pytest.fixture(scope="module")
def human_scene():
    return generate_scene(views=3, frames=40, size=(160, 120), seed=0, category="human")


def test_human_scene_is_in_millimetres_with_distorted_pixels(human_scene) -> None:
    from mbw.synth.cameras import distort

    sc = human_scene
    assert sc.skeleton.num_joints == 17 and sc.category == "human" and sc.metres_per_unit == 1e-3
    assert 1000 < sc.S[..., 2].max() < 1900  # head height in mm (crouching or standing)
    und = _project(sc.S, sc.K, sc.R, sc.t)
    assert np.abs(sc.dist[:, 0]).min() > 0.01
    np.testing.assert_allclose(sc.W, distort(und, sc.K[None], sc.dist[None]), atol=1e-3)
    assert np.abs(und - sc.W).max() > 0.1  # the distortion is not negligible
    assert np.ptp(sc.R, axis=0).max() == 0  # static cameras by default
    assert 0.5 < sc.visible.mean() < 0.98


def test_human_visibility_agrees_with_the_rendered_body(human_scene) -> None:
    """A visible joint's distorted pixel shows one of its own capsules (or a capsule at its
    depth); the render goes through the same lens."""
    sc = human_scene
    own = {j: {k for k, b in enumerate(sc.body.bones) if j in b} for j in range(sc.num_joints)}
    hits = total = 0
    for i in (0, 20, 39):
        for v in range(sc.num_views):
            _, _, ids = sc.render_buffers(i, v)
            q = np.round(sc.W[i, v]).astype(int)
            for j in np.flatnonzero(sc.visible[i, v]):
                total += 1
                hits += int(ids[q[j, 1], q[j, 0]] in own[j])
    assert total > 60 and hits / total > 0.8


def test_human_scene_cache_key_and_ground_truth(human_scene, tmp_path) -> None:
    from mbw.synth import scene_key

    assert scene_key(3, 40, (160, 120), 0, 0.015) != scene_key(3, 40, (160, 120), 0, 0.015, category="human")
    assert "human_static" in scene_key(3, 40, (160, 120), 0, 0.015, category="human")
    small = generate_scene(views=2, frames=3, size=(48, 32), seed=0, category="human", cameras="handheld")
    out = write_scene(small, tmp_path / "h")
    gt = load_ground_truth(out).arrays
    np.testing.assert_array_equal(gt["dist"], small.dist)
    assert float(gt["metres_per_unit"]) == 1e-3
    with pytest.raises(ConfigError, match="category"):
        generate_scene(views=2, frames=3, category="fish")
    with pytest.raises(ConfigError, match="cameras"):
        generate_scene(views=2, frames=3, category="human", cameras="drone")
