"""Propagation logic: segment planning, chained checked tracking, merging, propagate() and its cache."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import mbw.models.flow as flow_module
from mbw.sequence import MultiViewSequence
from mbw.tracking import (
    DIR_BACKWARD,
    DIR_BLEND,
    DIR_FORWARD,
    DIR_MANUAL,
    Segment,
    SegmentTrack,
    distance_to_manual,
    merge_tracks,
    plan_segments,
    propagate,
    run_chains,
)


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


def test_plan_segments_covers_gaps_in_both_directions():
    manual = np.zeros((12, 2), bool)
    manual[[0, 5, 6, 10], 0] = True
    manual[[4], 1] = True
    got = [(s.view, s.start, s.stop) for s in plan_segments(manual)]
    assert got == [
        (0, 0, 4),
        (0, 5, 1),  # gap 1..4 forward and backward
        (0, 6, 9),
        (0, 10, 7),  # gap 7..9
        (0, 10, 11),  # to the end
        (1, 4, 0),
        (1, 4, 11),
    ]
    capped = [(s.view, s.start, s.stop) for s in plan_segments(manual, max_distance=2)]
    assert (1, 4, 2) in capped and (1, 4, 6) in capped and (0, 0, 2) in capped
    assert Segment(0, 5, 1).frames().tolist() == [5, 4, 3, 2, 1]


def test_distance_to_manual():
    manual = np.zeros((6, 2), bool)
    manual[[1, 4], 0] = True
    d = distance_to_manual(manual)
    assert d[:, 0].tolist() == [1, 0, 1, 1, 0, 1]
    assert np.isinf(d[:, 1]).all()


def test_a_lost_joint_stays_lost_and_others_continue():
    calls = []

    def step(requests):
        out = []
        for _view, a, b, pts in requests:
            calls.append((a, b, len(pts)))
            err = np.full(len(pts), 0.5, np.float32)
            if a == 2:  # every joint still alive at step 2->3 fails except the first
                err[1:] = 5.0
            out.append((pts + 1.0, err, np.ones(len(pts), bool)))
        return out

    start = np.array([[0.0, 0], [10, 10], [np.nan, np.nan]], np.float32)
    (tr,) = run_chains([Segment(0, 0, 5)], [start], step, fb_threshold=2.0)
    assert calls == [(0, 1, 2), (1, 2, 2), (2, 3, 2), (3, 4, 1), (4, 5, 1)]
    np.testing.assert_allclose(tr.W[:, 0, 0], [1, 2, 3, 4, 5])
    assert np.isfinite(tr.W[:2, 1]).all() and np.isnan(tr.W[2:, 1]).all()
    assert np.isnan(tr.W[:, 2]).all()
    np.testing.assert_allclose(tr.error[:, 0], [0.5, 1.0, 1.5, 2.0, 2.5])


def test_merge_keeps_lower_accumulated_error_or_blends_by_distance():
    n, p = 5, 1
    W_manual = np.full((n, 1, p, 2), np.nan, np.float32)
    manual = np.zeros((n, 1), bool)
    manual[[0, 4], 0] = True
    W_manual[0, 0], W_manual[4, 0] = [[0, 0]], [[4, 4]]
    fwd = SegmentTrack(
        Segment(0, 0, 3),
        W=np.array([[[1, 1]], [[2, 2]], [[3, 3]]], np.float32),
        error=np.array([[0.1], [0.2], [9.0]], np.float32),
        step_error=np.zeros((3, 1), np.float32),
    )
    bwd = SegmentTrack(
        Segment(0, 4, 1),
        W=np.array([[[3.5, 3.5]], [[2.5, 2.5]], [[1.5, 1.5]]], np.float32),  # frames 3, 2, 1
        error=np.array([[0.1], [0.3], [np.nan]], np.float32),
        step_error=np.zeros((3, 1), np.float32),
    )
    r = merge_tracks([fwd, bwd], W_manual, manual)
    np.testing.assert_allclose(r.W[:, 0, 0, 0], [0, 1, 2, 3.5, 4])
    assert r.direction[:, 0, 0].tolist() == [DIR_MANUAL, DIR_FORWARD, DIR_FORWARD, DIR_BACKWARD, DIR_MANUAL]
    np.testing.assert_allclose(r.fb_error[:, 0, 0], [0, 0.1, 0.2, 0.1, 0])
    b = merge_tracks([fwd, bwd], W_manual, manual, merge="blend")
    # frame 2: both 2 frames away -> mean; frame 3: 3 from forward, 1 from backward -> 1/4, 3/4
    np.testing.assert_allclose(b.W[2, 0, 0, 0], 2.25)
    np.testing.assert_allclose(b.W[3, 0, 0, 0], 0.25 * 3 + 0.75 * 3.5)
    assert b.direction[2, 0, 0] == DIR_BLEND and b.direction[1, 0, 0] == DIR_FORWARD


def test_merge_drops_joints_where_the_two_directions_disagree():
    n = 4
    W_manual = np.full((n, 1, 2, 2), np.nan, np.float32)
    manual = np.zeros((n, 1), bool)
    manual[[0, 3], 0] = True
    W_manual[0, 0], W_manual[3, 0] = [[0, 0], [100, 0]], [[0, 0], [100, 0]]
    zeros = np.zeros((2, 2), np.float32)
    fwd = SegmentTrack(
        Segment(0, 0, 2), W=np.array([[[0, 0], [100, 0]]] * 2, np.float32), error=zeros, step_error=zeros
    )
    bwd_w = np.array([[[1, 0], [100, 0]], [[30, 0], [100, 0]]], np.float32)  # frames 2, 1
    bwd = SegmentTrack(Segment(0, 3, 1), W=bwd_w, error=zeros + 0.5, step_error=zeros)
    r = merge_tracks([fwd, bwd], W_manual, manual, agree=0.05)  # 5% of a ~100 px extent
    assert r.valid[1, 0].tolist() == [False, True]  # 30 px apart: dropped
    assert r.valid[2, 0].tolist() == [True, True]  # 1 px apart: kept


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
    r = propagate(MultiViewSequence.from_arrays([frames]), W_manual, manual, progress=False)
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
    with pytest.raises(ValueError, match="sequence has"):
        seq = MultiViewSequence.from_arrays([frames])
        propagate(seq, np.zeros((5, 1, 2, 2)), np.zeros((5, 1), bool), progress=False)


def test_cache_hit_on_the_second_call_and_miss_on_new_settings(tmp_path, monkeypatch):
    n = 8
    frames, shifts = shifted_sequence(n)
    W_manual = np.full((n, 1, 3, 2), np.nan, np.float32)
    manual = np.zeros((n, 1), bool)
    manual[0, 0] = True
    W_manual[0, 0] = [[40, 40], [60, 50], [80, 30]]
    seq = MultiViewSequence.from_arrays([frames])
    first = propagate(seq, W_manual, manual, cache_dir=str(tmp_path), progress=False)
    assert len(list(tmp_path.glob("tracks-*.npz"))) == 1

    def boom(*args, **kwargs):
        raise AssertionError("recomputed despite a cached result")

    monkeypatch.setattr(flow_module, "run_propagation", boom)
    second = propagate(seq, W_manual, manual, cache_dir=str(tmp_path), progress=False)
    np.testing.assert_array_equal(first.W, second.W)
    np.testing.assert_array_equal(first.fb_error, second.fb_error)
    with pytest.raises(AssertionError, match="recomputed"):
        propagate(seq, W_manual, manual, cache_dir=str(tmp_path), fb_threshold=1.0, progress=False)
    W2 = W_manual.copy()
    W2[0, 0, 0] += 1
    with pytest.raises(AssertionError, match="recomputed"):
        propagate(seq, W2, manual, cache_dir=str(tmp_path), progress=False)


def test_arrival_error_at_the_next_label_is_removed_linearly_or_gated():
    n = 5
    W_manual = np.full((n, 1, 2, 2), np.nan, np.float32)
    manual = np.zeros((n, 1), bool)
    manual[[0, 4], 0] = True
    W_manual[0, 0] = [[0, 0], [50, 0]]
    W_manual[4, 0] = [[4, 0], [54, 0]]
    # forward track drifting +1 px/frame in y on joint 0, +10 px/frame on joint 1; reaches frame 4
    t = np.arange(1, 5, dtype=np.float32)
    W = np.stack([np.stack([t, t], -1), np.stack([50 + t, 10 * t], -1)], 1)  # (4, 2, 2)
    fwd = SegmentTrack(Segment(0, 0, 4), W=W, error=np.zeros((4, 2), np.float32), step_error=np.zeros((4, 2)))
    assert [(s.start, s.stop) for s in plan_segments(manual, reach_labels=True)] == [(0, 4), (4, 0)]
    plain = merge_tracks([fwd], W_manual, manual)
    np.testing.assert_allclose(plain.W[1:4, 0, 0, 1], [1, 2, 3])
    lin = merge_tracks([fwd], W_manual, manual, drift="linear")
    np.testing.assert_allclose(lin.W[1:4, 0, :, 1], 0, atol=1e-5)  # drift removed
    np.testing.assert_allclose(lin.W[1:4, 0, 0, 0], [1, 2, 3])
    np.testing.assert_array_equal(lin.W[4, 0], W_manual[4, 0])  # the label itself is kept
    gated = merge_tracks([fwd], W_manual, manual, drift_gate=0.2)  # 20% of the 50 px label extent
    assert gated.valid[1:4, 0, 0].all() and not gated.valid[1:4, 0, 1].any()
