"""Stage functions of the bootstrap loop: boxes for every sample, the pass-through filter."""

from __future__ import annotations

import numpy as np

from mbw.bootstrap.stages import compute_boxes
from mbw.filters import PassThroughFilter


def test_boxes_interpolate_between_known_frames_and_grow():
    n, p = 11, 4
    W = np.full((n, 1, p, 2), np.nan, np.float32)
    W[0, 0] = [[10, 10], [20, 10], [10, 20], [20, 20]]
    W[10, 0] = W[0, 0] + 40
    box = compute_boxes(W, [(100, 80)], pad=0.0, smooth=1, grow=1.0)
    np.testing.assert_allclose(box[0, 0], [10, 10, 20, 20], atol=1e-4)
    np.testing.assert_allclose(box[5, 0], [30, 30, 40, 40], atol=1e-4)  # half way
    grown = compute_boxes(W, [(100, 80)], pad=0.0, smooth=1, grow=2.0)
    np.testing.assert_allclose(grown[5, 0], [25, 25, 45, 45], atol=1e-4)
    np.testing.assert_allclose(grown[0, 0], [10, 10, 20, 20], atol=1e-4)  # known boxes unchanged


def test_boxes_clip_and_fall_back_to_the_whole_image():
    W = np.full((3, 2, 2, 2), np.nan, np.float32)
    W[1, 0] = [[-5, -5], [50, 50]]
    box = compute_boxes(W, [(40, 30), (64, 48)], pad=0.0, smooth=1)
    assert box[:, 0].min() >= 0 and box[:, 0, 2].max() <= 40 and box[:, 0, 3].max() <= 30
    np.testing.assert_array_equal(box[:, 1], np.tile([0, 0, 64, 48], (3, 1)))


def test_pass_through_filter_accepts_samples_with_enough_joints():
    W = np.zeros((2, 1, 4, 2), np.float32)
    W[1, 0, :3] = np.nan
    res = PassThroughFilter(0.5).fit(W, np.ones((2, 1), bool)).score(W)
    assert res.accept.tolist() == [[True], [False]]
    np.testing.assert_array_equal(res.W_hat, W)


def test_correct_candidates_fixes_a_joint_from_the_mirrored_pass_and_keeps_manual_samples():
    from mbw.bootstrap.stages import correct_candidates
    from mbw.filters import TriangulationFilter
    from mbw.inference import Hypotheses
    from mbw.labels import JointState
    from mbw.skeleton import Skeleton

    rng = np.random.default_rng(1)
    proj = np.zeros((3, 3, 4))  # three affine cameras
    for v, yaw in enumerate((0.0, 0.9, -1.1)):
        R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        proj[v, :2, :3], proj[v, :2, 3], proj[v, 2, 3] = 40 * R[:2], (160, 120), 1
    X = rng.normal(0, 1, (6, 3)) + np.linspace(0, 0.5, 10)[:, None, None] * np.array([1.0, 0, 0])  # (N, P, 3)
    W = (np.einsum("vij,npj->nvpi", proj[:, :2, :3], X) + proj[None, :, None, :2, 3]).astype(np.float32)
    sk = Skeleton(names=("a", "l1", "r1", "l2", "r2", "b"), bones=((0, 1), (0, 2), (1, 3), (2, 4), (0, 5)),
                  pairs=((1, 3), (2, 4)))
    cand = W.copy()
    cand[5, 0, 5] = W[5, 0, 0]  # joint 5 on joint 0 in view 0
    manual = np.zeros((10, 3), bool)
    manual[2] = True
    cand[2, 1, 4] += 30.0  # a manual label the prior disagrees with: still kept as it is
    flip = np.stack([cand, cand], -2)  # (N, V, P, 2, 2) the mirrored pass: the right place at frame 5
    flip[5, 0, 5, 0] = W[5, 0, 5]
    hyp = Hypotheses(xy=cand[..., None, :], value=np.full((10, 3, 6, 1), 0.8, np.float32), xy_flip=flip,
                     value_flip=np.full((10, 3, 6, 2), 0.8, np.float32))
    out, joint, cost = correct_candidates(TriangulationFilter(proj), cand, manual, sk, hyp)
    assert joint[5, 0, 5] == JointState.CORRECTED and np.abs(out[5, 0, 5] - W[5, 0, 5]).max() < 1e-3
    assert np.array_equal(out[2], cand[2]) and (joint[2] == JointState.ACCEPTED).all() and (cost[2] == 0).all()
    rest = np.ones(joint.shape, bool)
    rest[5, :, 5] = rest[2] = False
    assert (joint[rest] == JointState.ACCEPTED).all() and np.array_equal(out[rest], cand[rest])
    assert out.dtype == np.float32 and joint.shape == cost.shape == (10, 3, 6)


def test_correct_swaps_stage_leaves_manual_samples_and_can_be_switched_off():
    from mbw.bootstrap.stages import correct_swaps
    from mbw.swaps import SwapConfig
    from mbw.synth.scene import generate_scene

    sc = generate_scene(views=3, frames=120, seed=2)
    sk = sc.skeleton
    W = sc.W + np.random.default_rng(0).normal(0.0, 1.0, sc.W.shape).astype(np.float32)
    manual = np.zeros(W.shape[:2], bool)
    manual[::30] = True
    W_manual = np.where(manual[..., None, None], W, np.nan)
    bad = W.copy()
    leg = [pr for pr in sk.pairs if "front" in sk.names[pr[0]]]
    for a, b in leg:  # the front legs exchanged in view 1 on frames 40-59, and on a manual frame's candidate
        bad[40:60, 1, a], bad[40:60, 1, b] = W[40:60, 1, b], W[40:60, 1, a]
        bad[60, 1, a], bad[60, 1, b] = W[60, 1, b], W[60, 1, a]
    fixed, exchanged = correct_swaps(bad, manual, W_manual, sk, SwapConfig())
    joints = sorted({j for pr in leg for j in pr})
    assert exchanged[40:60, 1][:, joints].mean() > 0.8
    np.testing.assert_array_equal(fixed[manual], bad[manual])  # manual samples as they came
    assert not exchanged[manual].any()
    same, none = correct_swaps(bad, manual, W_manual, sk, SwapConfig(enabled=False))
    assert same is bad and not none.any()
