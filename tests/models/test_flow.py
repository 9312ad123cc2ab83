"""FlowPropagation LightningModule: lockstep batches, trainer.predict, occlusion, dense-flow reuse."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mbw.models.flow import FlowPropagation, run_propagation
from mbw.sequence import MultiViewSequence
from mbw.tracking import Segment, plan_segments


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
    module = FlowPropagation(MultiViewSequence.from_arrays([frames]), backend=backend)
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
    seq = MultiViewSequence.from_arrays(frames)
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
    module = FlowPropagation(MultiViewSequence.from_arrays([frames]), backend="dis")
    tracks = run_propagation(module, W_manual, manual, batch_size=2, progress=False)
    assert [t.segment for t in tracks] == plan_segments(manual)
    # forward and backward segments of the gap share each pair's flow
    # 20 steps over 11 distinct pairs: 11 computed, 1 shared within a call, 8 from the store
    assert module.backend.computed == 11 and module.backend.store.hits == 8
    assert module.frames_decoded == 12


def test_bad_threshold_is_rejected():
    with pytest.raises(ValueError, match="fb_threshold"):
        FlowPropagation(None, fb_threshold=0)
