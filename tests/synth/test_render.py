"""The rasteriser: capsule occlusion and visibility, textured background and body."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.synth.render import (
    BackgroundCaster,
    Body,
    joint_tolerance,
    joint_visibility,
    make_textures,
    project,
    render_capsules,
    spectral_noise,
)
from mbw.synth.scene import generate_scene

SIZE = (96, 72)
K = np.array([[80.0, 0.0, 48.0], [0.0, 80.0, 36.0], [0.0, 0.0, 1.0]])
EYE, ZERO = np.eye(3), np.zeros(3)


@pytest.fixture(scope="module")
def textures():
    return make_textures(np.random.default_rng(0))


@pytest.fixture(scope="module")
def scene():
    return generate_scene(views=2, frames=20, size=SIZE, seed=0)


def _two_bars() -> tuple[np.ndarray, Body]:
    """A far horizontal bar (joints 0-1) whose joint 0 sits behind a near vertical bar (2-3)."""
    X = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, -0.5, 3.0], [0.0, 0.5, 3.0]])
    body = Body(bones=np.array([[0, 1], [2, 3]]), radii=np.array([[0.1, 0.1], [0.1, 0.1]]),
                vertical=np.array([False, True]), tint=np.ones((2, 3)),
                tex_offset=np.zeros((2, 2)), forward_joints=(0, 1))
    return X, body


def test_nearer_capsule_hides_a_joint(textures) -> None:
    X, body = _two_bars()
    vis = joint_visibility(X, K, EYE, ZERO, SIZE, body.bones, body.radii)
    assert vis.tolist() == [False, True, True, True]
    image = np.zeros((SIZE[1], SIZE[0], 3), np.float32)
    image, zbuf, ids = render_capsules(image, X, K, EYE, ZERO, body, textures.coat)
    uv, _ = project(X, K, EYE, ZERO)
    px = np.round(uv).astype(int)
    assert ids[px[0, 1], px[0, 0]] == 1  # the near bar covers joint 0
    assert ids[px[1, 1], px[1, 0]] == 0
    assert zbuf[px[0, 1], px[0, 0]] == pytest.approx(3.0 - 0.1, abs=1e-6)
    assert np.isinf(zbuf[0, 0]) and ids[0, 0] == -1
    assert (image[ids >= 0] > 0).all() and (image[ids < 0] == 0).all()
    # moving the near bar aside reveals the joint
    X2 = X.copy()
    X2[2:, 0] -= 0.6
    assert joint_visibility(X2, K, EYE, ZERO, SIZE, body.bones, body.radii).all()


def test_joints_outside_the_image_are_invisible() -> None:
    X, body = _two_bars()
    X = X + np.array([5.0, 0.0, 0.0])
    vis = joint_visibility(X, K, EYE, ZERO, SIZE, body.bones, body.radii)
    assert not vis.any()


def test_visibility_agrees_with_the_zbuffer(scene) -> None:
    tol = joint_tolerance(scene.num_joints, scene.body.bones, scene.body.radii)
    w, h = scene.size
    checked = 0
    for i in (0, 7, 19):
        for v in range(scene.num_views):
            _, zbuf, _ = scene.render_buffers(i, v)
            uv, xc = project(scene.S[i].astype(float), scene.K[v], scene.R[i, v], scene.t[i, v])
            q = np.round(uv).astype(int)
            inside = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
            expect = np.zeros(scene.num_joints, bool)
            qi = q[inside]
            expect[inside] = zbuf[qi[:, 1], qi[:, 0]] >= xc[inside, 2] - tol[inside]
            np.testing.assert_array_equal(scene.visible[i, v], expect)
            checked += int(inside.sum())
    assert checked > 50


def test_frames_are_textured_and_the_animal_stands_out(scene, textures) -> None:
    image, _, ids = scene.render_buffers(10, 0)
    assert image.shape == (SIZE[1], SIZE[0], 3) and image.dtype == np.uint8
    body = ids >= 0
    assert body.sum() > 150  # the animal covers a good part of the frame
    g = image.astype(np.float64).mean(-1)
    patches = g[: 72 // 8 * 8, : 96 // 8 * 8].reshape(9, 8, 12, 8).transpose(0, 2, 1, 3).reshape(-1, 64)
    assert np.median(patches.std(-1)) > 2.0  # local texture almost everywhere
    # texture on the body itself
    assert g[body].std() > 10.0
    # against the background drawn alone, the animal's pixels differ clearly
    bg = BackgroundCaster(scene.K[0], scene.size).render(scene.textures, scene.R[10, 0], scene.t[10, 0])
    diff = np.abs(image.astype(np.float64) - bg).mean(-1)
    assert diff[body].mean() > 25.0
    assert diff[~body].mean() < diff[body].mean() / 3


def test_background_moves_with_the_camera(scene) -> None:
    a = scene.render(0, 1).astype(np.float64)
    b = scene.render(19, 1).astype(np.float64)
    assert np.abs(a - b).mean() > 3.0


def test_spectral_noise_is_normalised_and_tileable() -> None:
    n = spectral_noise(np.random.default_rng(0), (64, 96), 1.0, 0.1)
    assert n.shape == (64, 96) and n.dtype == np.float32
    assert abs(float(n.mean())) < 1e-5 and float(n.std()) == pytest.approx(1.0, abs=1e-4)
    # periodic: the wrap-around step is no larger than typical neighbouring steps
    inner = np.abs(np.diff(n, axis=1)).mean()
    assert np.abs(n[:, 0] - n[:, -1]).mean() < 2.0 * inner
