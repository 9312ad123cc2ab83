"""Propagation logic (pure numpy): segment planning, chained checked tracking, merging."""

from __future__ import annotations

import numpy as np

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
    run_chains,
)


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


def test_flow_settings_that_cannot_work_fail_when_made():
    """RAFT without weights (it would track with random weights), weights for another backend, a
    non-positive tolerance: a ConfigError when the FlowConfig is made, so ``mbw fit`` and
    ``mbw track`` stop before any work."""
    import pytest

    from mbw.errors import ConfigError
    from mbw.tracking import FlowConfig

    assert FlowConfig(backend="raft_small", weights="raft_small.pth").weights == "raft_small.pth"
    for bad, says in ((dict(backend="raft"), "needs weights"), (dict(backend="raft_large"), "needs weights"),
                      (dict(weights="w.pth"), "only apply to RAFT"), (dict(fb_threshold=0.0), "must be > 0")):
        with pytest.raises(ConfigError, match=says):
            FlowConfig(**bad)
