"""Flow backends: known displacements, forward-backward check, bounds, RAFT building and weights."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from mbw.errors import ConfigError, InputError
from mbw.models.flow_backends import (
    DISBackend,
    LucasKanadeBackend,
    RaftBackend,
    TrackRequest,
    build_backend,
    fb_check_dense,
    in_image,
    known_raft_weights,
    load_raft,
    patch_ncc,
    sample_bilinear,
)


def texture(h: int, w: int, seed: int = 0, sigma: float = 1.5) -> np.ndarray:
    """(H, W, 3) uint8 smooth random texture with good local contrast."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), sigma)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


def warp(img: np.ndarray, angle_deg: float, shift: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Rotate ``img`` about its centre and translate; returns (warped, 2x3 affine)."""
    h, w = img.shape[:2]
    A = cv2.getRotationMatrix2D((w / 2, h / 2), angle_deg, 1.0)
    A[:, 2] += shift
    return cv2.warpAffine(img, A, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT), A


def apply(A: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ A[:, :2].T + A[:, 2]


@pytest.fixture(scope="module")
def pair():
    src = texture(120, 160, seed=1)
    dst, A = warp(src, 3.0, (2.5, -1.5))
    rng = np.random.default_rng(0)
    pts = rng.uniform([40, 35], [120, 85], (12, 2)).astype(np.float32)
    return src, dst, pts, apply(A, pts)


@pytest.mark.parametrize(("backend", "tol"), [(LucasKanadeBackend(), 0.3), (DISBackend(), 0.6)])
def test_translated_rotated_texture_gives_known_displacement(pair, backend, tol):
    src, dst, pts, expected = pair
    a, b = backend.prepare(src), backend.prepare(dst)
    ((new, err, ok),) = backend.track([TrackRequest(a, b, pts)])
    assert ok.all()
    assert np.abs(new - expected).max() < tol
    assert np.nanmax(err) < 1.0  # consistent forward and backward


def test_patch_ncc_scores_same_content_high_and_a_new_patch_low():
    src = cv2.cvtColor(texture(80, 100, seed=4), cv2.COLOR_RGB2GRAY)
    dst = np.roll(src, 3, axis=1)  # content moves 3 px right
    dst[20:60, 60:100] = cv2.cvtColor(texture(40, 40, seed=9), cv2.COLOR_RGB2GRAY)  # occluder
    flat = np.full_like(src, 128)
    pa = np.array([[30.0, 40], [78, 40]], np.float32)
    score = patch_ncc(src, dst, pa, pa + [3, 0])
    assert score[0] > 0.99 and score[1] < 0.5
    assert patch_ncc(flat, flat, pa, pa).tolist() == [1.0, 1.0]
    assert patch_ncc(src, flat, pa, pa).tolist() == [0.0, 0.0]


def test_sample_bilinear_is_exact_on_linear_fields_and_nan_outside():
    h, w = 9, 13
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    field = np.stack([2 * xx + 1, -yy + 0.5 * xx], -1)  # (H, W, 2)
    pts = np.array([[3.25, 4.5], [0, 0], [12, 8], [12.5, 3], [-0.1, 2], [np.nan, 1]], np.float32)
    got = sample_bilinear(field, pts)
    np.testing.assert_allclose(got[:3, 0], 2 * pts[:3, 0] + 1, atol=1e-5)
    np.testing.assert_allclose(got[:3, 1], -pts[:3, 1] + 0.5 * pts[:3, 0], atol=1e-5)
    assert np.isnan(got[3:]).all()
    assert in_image(pts, w, h).tolist() == [True, True, True, False, False, False]


def test_dense_points_leaving_the_image_become_invalid():
    fwd = np.zeros((20, 30, 2), np.float32)
    fwd[..., 0] = 5.0  # everything moves 5 px right
    bwd = -fwd
    pts = np.array([[10.0, 10], [27.0, 10]], np.float32)
    new, err, ok = fb_check_dense(pts, fwd, bwd)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(new[0], [15, 10])
    assert err[0] == pytest.approx(0.0, abs=1e-5)
    assert np.isnan(new[1]).all() and np.isnan(err[1])


def test_lk_points_starting_outside_are_invalid(pair):
    src, dst, _, _ = pair
    lk = LucasKanadeBackend()
    ((new, err, ok),) = lk.track(
        [TrackRequest(lk.prepare(src), lk.prepare(dst), np.array([[-5.0, 3], [np.nan, 2]]))]
    )
    assert not ok.any() and np.isnan(new).all()


def test_dense_flow_of_a_pair_is_reused_in_reverse(pair):
    src, dst, pts, _ = pair
    dis = DISBackend()
    a, b = dis.prepare(src), dis.prepare(dst)
    dis.track([TrackRequest(a, b, pts, key=(0, 3, 4))])
    ((back, _, ok),) = dis.track([TrackRequest(b, a, pts, key=(0, 4, 3))])
    assert dis.store.hits == 1 and dis.store.misses == 1
    ref = fb_check_dense(pts, dis._dis.calc(b, a, None), dis._dis.calc(a, b, None))
    np.testing.assert_allclose(back[ok], ref[0][ok], atol=1e-4)


def test_raft_builds_without_weights_and_runs_a_forward_pass():
    torch.manual_seed(0)
    raft = RaftBackend("raft_small", weights=None, device="cpu", num_flow_updates=2)
    src = texture(44, 60, seed=3)
    dst = np.roll(src, 2, axis=1)
    assert RaftBackend.padded_size(44, 60) == (128, 128)
    flow = raft.flow_batch(src[None], dst[None])
    assert flow.shape == (1, 44, 60, 2) and np.isfinite(flow).all()
    pts = np.array([[10.0, 10], [30, 20]], np.float32)
    results = raft.track([TrackRequest(raft.prepare(src), raft.prepare(dst), pts, key=(0, 0, 1))] * 2)
    assert len(results) == 2
    new, err, ok = results[0]
    assert new.shape == (2, 2) and err.shape == (2,) and ok.shape == (2,)


def test_raft_weights_missing_mismatched_or_corrupt_are_clear_errors(tmp_path):
    missing = tmp_path / "nope.pth"
    with pytest.raises(InputError, match="nope.pth: RAFT weights file not found"):
        build_backend("raft", weights=str(missing))
    small = tmp_path / "small.pth"
    torch.save(load_raft("raft_small", None).state_dict(), small)
    with pytest.raises(InputError, match=r"small.pth: weights do not match raft_large"):
        load_raft("raft_large", small)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="junk.pth: not a readable torch weights file"):
        load_raft("raft_small", junk)
    model = load_raft("raft_small", small)  # a matching local file loads
    ref = torch.load(small, weights_only=True)
    assert all(torch.equal(model.state_dict()[k], v) for k, v in ref.items())


def test_known_weights_metadata_lists_files_without_downloading():
    names = {w.file_name for w in known_raft_weights()}
    assert any(n.startswith("raft_large") for n in names) and any(n.startswith("raft_small") for n in names)


def test_build_backend_rejects_unknown_names_and_stray_weights():
    with pytest.raises(ConfigError, match="unknown flow backend"):
        build_backend("farneback")
    with pytest.raises(ConfigError, match="takes no weights"):
        build_backend("lk", weights="x.pth")


def test_lk_crop_around_the_points_matches_the_full_frame():
    src = texture(360, 640, seed=8)
    dst, A = warp(src, 1.0, (3.0, 2.0))
    pts = np.random.default_rng(2).uniform([300, 150], [380, 220], (8, 2)).astype(np.float32)
    full, crop = LucasKanadeBackend(crop=False), LucasKanadeBackend(crop=True)
    assert crop._crop(src, dst, pts)[0].shape[:2] != src.shape[:2]  # the crop is used
    ((a, ea, oka),) = full.track([TrackRequest(full.prepare(src), full.prepare(dst), pts)])
    ((b, eb, okb),) = crop.track([TrackRequest(crop.prepare(src), crop.prepare(dst), pts)])
    assert oka.all() and okb.all()
    np.testing.assert_allclose(a, b, atol=0.02)
    assert np.abs(b - apply(A, pts)).max() < 0.3
