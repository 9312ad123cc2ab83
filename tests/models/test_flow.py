"""FlowPropagation and propagate(): lockstep batches, trainer.predict, occlusion, dense-flow reuse, the cache."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import mbw.models.flow as flow_module
from mbw.io.frames import ArraySource
from mbw.models.flow import FlowPropagation, propagate, run_propagation
from mbw.sequence import MultiViewSequence
from mbw.tracking import DIR_BACKWARD, DIR_FORWARD, FlowConfig, Segment, plan_segments


def texture(h: int, w: int, seed: int, sigma: float = 1.5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), sigma)
    return ((img - img.min()) / np.ptp(img) * 255).astype(np.uint8)


def occluder_sequence(seed: int, n: int = 24, h: int = 96, w: int = 160) -> list[np.ndarray]:
    """Background moving +1 px/frame; a 44x44 textured patch sliding left 4 px/frame over it."""
    bg = texture(h, w + n, seed)
    occ = texture(44, 44, seed + 100, sigma=2.0)
    frames = []
    for i in range(n):
        f = bg[:, n - i : n - i + w].copy()
        x0 = 120 - 4 * i
        xs, xe = max(x0, 0), min(x0 + 44, w)
        if xe > xs:
            f[26:70, xs:xe] = occ[:, xs - x0 : xe - x0]
        frames.append(f)
    return frames


@pytest.mark.parametrize("backend", ["lk", "dis"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_point_driven_into_occlusion_is_lost_and_others_are_kept(backend, seed):
    frames = occluder_sequence(seed)
    module = FlowPropagation(MultiViewSequence([ArraySource(f) for f in [frames]]), backend=backend)
    pts = np.array([[60.0, 48], [30, 15]], np.float32)  # joint 0 gets covered near frame 12
    (tr,) = module.predict_step([(Segment(0, 0, len(frames) - 1), pts)])
    truth = 60 + np.arange(1, len(frames))
    lost = np.isnan(tr.W[:, 0, 0])
    assert lost[12:].all()  # covered from frame 12 on (index 11 = frame 12)
    assert np.nanmax(np.abs(tr.W[:, 0, 0] - truth)) < 3.0  # never followed the occluder
    assert np.isfinite(tr.W[:, 1]).all()  # per-joint validity: the other joint is kept
    np.testing.assert_allclose(tr.W[:, 1, 0], 30 + np.arange(1, len(frames)), atol=1.0)


def test_lockstep_batch_equals_one_segment_at_a_time():
    frames = [occluder_sequence(5)[:10], occluder_sequence(6)[:10]]
    seq = MultiViewSequence([ArraySource(f) for f in frames])
    items = [
        (Segment(0, 0, 9), np.array([[30.0, 15], [100, 80]], np.float32)),
        (Segment(1, 9, 2), np.array([[40.0, 20]], np.float32)),
        (Segment(0, 5, 9), np.array([[20.0, 80]], np.float32)),
    ]
    batched = FlowPropagation(seq).predict_step(items)
    single = [FlowPropagation(seq).predict_step([it])[0] for it in items]
    for a, b in zip(batched, single, strict=True):
        assert a.segment == b.segment
        np.testing.assert_array_equal(a.W, b.W)
        np.testing.assert_array_equal(a.error, b.error)


def test_trainer_predict_runs_every_segment_and_dense_flow_is_shared():
    frames = occluder_sequence(7)[:12]
    manual = np.zeros((12, 1), bool)
    manual[[0, 11], 0] = True
    W_manual = np.full((12, 1, 1, 2), np.nan, np.float32)
    W_manual[0, 0], W_manual[11, 0] = [[30, 15]], [[41, 15]]
    module = FlowPropagation(MultiViewSequence([ArraySource(f) for f in [frames]]), backend="dis")
    tracks = run_propagation(module, W_manual, manual, batch_size=2, progress=False)
    assert [t.segment for t in tracks] == plan_segments(manual)
    # forward and backward segments of the gap share each pair's flow
    # 20 steps over 11 distinct pairs: 11 computed, 1 shared within a call, 8 from the store
    assert module.backend.computed == 11 and module.backend.store.hits == 8
    assert module.frames_decoded == 12


def test_bad_threshold_is_rejected():
    with pytest.raises(ValueError, match="fb_threshold"):
        FlowPropagation(None, fb_threshold=0)


def shifted_sequence(n: int = 16, h: int = 96, w: int = 128, velocity=(1.5, 0.75), seed: int = 0):
    """Frames of a textured image translating by ``velocity`` px/frame and the translation per frame."""
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.random((h + 80, w + 80, 3)).astype(np.float32), (0, 0), 1.5)
    tex = ((tex - tex.min()) / np.ptp(tex) * 255).astype(np.uint8)
    shifts = np.array([[velocity[0] * i, velocity[1] * i] for i in range(n)], np.float32)
    frames = []
    for dx, dy in shifts:
        A = np.float32([[1, 0, dx - 40], [0, 1, dy - 40]])
        frames.append(cv2.warpAffine(tex, A, (w, h), flags=cv2.INTER_CUBIC))
    return frames, shifts


def test_propagation_from_two_labels_meets_in_the_middle():
    n = 16
    frames, shifts = shifted_sequence(n)
    rng = np.random.default_rng(1)
    p0 = rng.uniform([30, 25], [90, 60], (6, 2)).astype(np.float32)
    gt = p0[None] + shifts[:, None]  # (N, P, 2)
    W_manual = np.full((n, 1, 6, 2), np.nan, np.float32)
    manual = np.zeros((n, 1), bool)
    manual[[0, n - 1], 0] = True
    W_manual[0, 0], W_manual[n - 1, 0] = gt[0], gt[n - 1] + 0.25  # labels need not agree with the flow
    r = propagate(MultiViewSequence([ArraySource(f) for f in [frames]]), W_manual, manual, progress=False)
    assert r.W.shape == (n, 1, 6, 2) and r.fb_error.shape == (n, 1, 6) and r.distance.shape == (n, 1)
    assert r.valid.all()
    np.testing.assert_array_equal(r.W[[0, n - 1], 0], W_manual[[0, n - 1], 0])  # labels kept exactly
    assert np.abs(r.W[:, 0] - gt).max() < 0.6
    assert r.distance[:, 0].tolist() == [min(i, n - 1 - i) for i in range(n)]
    d = r.direction[1:-1, 0]
    assert (d == DIR_FORWARD).any() and (d == DIR_BACKWARD).any()
    # near each label its own track has accumulated less error, so it is mostly the one kept
    assert (d[:3] == DIR_FORWARD).mean() > 0.5 and (d[-3:] == DIR_BACKWARD).mean() > 0.5


def test_propagate_checks_label_shapes():
    frames, _ = shifted_sequence(4)
    with pytest.raises(ValueError, match="W_manual must be"):
        seq = MultiViewSequence([ArraySource(f) for f in [frames]])
        propagate(seq, np.zeros((5, 1, 2, 2)), np.zeros((5, 1), bool), progress=False)


def test_cache_hit_on_the_second_call_and_miss_on_new_settings(tmp_path, monkeypatch):
    n = 8
    frames, shifts = shifted_sequence(n)
    W_manual = np.full((n, 1, 3, 2), np.nan, np.float32)
    manual = np.zeros((n, 1), bool)
    manual[0, 0] = True
    W_manual[0, 0] = [[40, 40], [60, 50], [80, 30]]
    seq = MultiViewSequence([ArraySource(f) for f in [frames]])
    first = propagate(seq, W_manual, manual, cache_dir=str(tmp_path), progress=False)
    assert len(list(tmp_path.glob("tracks-*.npz"))) == 1

    def boom(*args, **kwargs):
        raise AssertionError("recomputed despite a cached result")

    monkeypatch.setattr(flow_module, "run_propagation", boom)
    second = propagate(seq, W_manual, manual, cache_dir=str(tmp_path), progress=False)
    np.testing.assert_array_equal(first.W, second.W)
    np.testing.assert_array_equal(first.fb_error, second.fb_error)
    with pytest.raises(AssertionError, match="recomputed"):
        propagate(seq, W_manual, manual, FlowConfig(fb_threshold=1.0), cache_dir=str(tmp_path), progress=False)
    W2 = W_manual.copy()
    W2[0, 0, 0] += 1
    with pytest.raises(AssertionError, match="recomputed"):
        propagate(seq, W2, manual, cache_dir=str(tmp_path), progress=False)
