"""Correcting joints: chain swap test, Viterbi over hypotheses, top-2 replacing a wrong top-1, rejection.

The prior is played by DLT triangulation with the 3 known (affine) cameras, reprojected: a real
multi-view model that does not know the true 3D.
"""

import numpy as np

from mbw.bootstrap.correct import (
    CorrectConfig,
    Kind,
    choose,
    correct,
    hypothesis_set,
    leave_one_out,
    limb_chains,
    swap_test,
    viterbi,
)
from mbw.filters import TriangulationFilter
from mbw.labels import JointState

PAIRS = ((1, 2), (3, 4), (5, 6))  # ears; a leg: hips, paws
BONES = ((0, 1), (0, 2), (0, 3), (0, 4), (3, 5), (4, 6), (0, 7))


def cameras():
    """(3, 3, 4) weak-perspective cameras as affine projection matrices."""
    proj = np.zeros((3, 3, 4))
    for v, (yaw, pitch) in enumerate(((0.0, 0.1), (0.9, -0.2), (-1.1, 0.3))):
        Ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
        proj[v, :2, :3] = 40 * (Rx @ Ry)[:2]
        proj[v, :2, 3] = (160, 120)
        proj[v, 2, 3] = 1
    return proj


PRIOR = TriangulationFilter(cameras())


def reproject(W):
    return PRIOR.reproject(W)


def scene(n=12, seed=0):
    """(N, 3, 8, 2) an 8-joint shape turning and walking, seen by the 3 cameras."""
    rng = np.random.default_rng(seed)
    X0 = rng.normal(0, 1, (8, 3))
    proj = cameras()
    W = np.empty((n, 3, 8, 2), np.float32)
    for t in range(n):
        a = 0.05 * t
        Rt = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        X = X0 @ Rt.T + (0.05 * t, 0, 0)
        W[t] = np.einsum("vij,pj->vpi", proj[:, :2, :3], X) + proj[:, None, :2, 3]
    return W


def test_limb_chains_join_the_pairs_of_one_limb():
    assert limb_chains(PAIRS, BONES) == [[(1, 2)], [(3, 4), (5, 6)]]
    assert limb_chains((), BONES) == []


def test_swap_test_recovers_a_planted_swap_of_a_leg_in_one_view():
    W = scene()
    bad = W.copy()
    bad[4:8, 1, [3, 4, 5, 6]] = W[4:8, 1, [4, 3, 6, 5]]  # the whole leg chain swapped in view 1
    chains = limb_chains(PAIRS, BONES)
    fixed, swapped = swap_test(bad, chains, reproject)
    assert swapped.shape == (12, 3, 2)
    assert swapped[4:8, 1, 1].all() and swapped.sum() == 4  # only there, only that chain
    assert np.allclose(fixed, W, atol=1e-4)


def test_viterbi_is_the_minimum_cost_path():
    unary = np.array([[0.0, 1.0], [0.6, 0.5], [0.0, 1.0]])[:, None]  # (T=3, S=1, K=2)
    switch = np.array([[[0.0, 0.3], [0.3, 0.0]]])  # (S, K, K)
    assert viterbi(unary, lambda t: switch)[:, 0].tolist() == [0, 0, 0]  # 0.6 < 0.5 + 2 * 0.3
    assert viterbi(unary, lambda t: 0 * switch)[:, 0].tolist() == [0, 1, 0]


def test_viterbi_keeps_the_smooth_track_where_one_frame_of_the_prior_is_off():
    W = scene(n=10)
    diag = np.full((10, 3), 100.0)
    smooth = W[..., None, :]  # (N, V, P, 1, 2) the true, smooth track
    jumpy = smooth.copy()
    jumpy[4, 0, 2] += (6.0, 0.0)  # one frame 6% of the box away (closer than the reject cost)
    prior = W.copy()
    prior[4, 0, 2] = jumpy[4, 0, 2, 0]  # the prior's prediction agrees with the jump there
    hyp = hypothesis_set(W, peaks=np.concatenate([jumpy, smooth], -2))  # candidate, jumpy, smooth
    hyp.xy[4, 0, 2, 0] = np.nan  # no candidate on that frame
    cfg = CorrectConfig(motion_weight=0.0)
    choice, _ = choose(hyp, prior, diag, cfg)
    assert choice[4, 0, 2] == 1  # without a motion cost the prior's jump wins
    cfg.motion_weight = 1.0
    choice, _ = choose(hyp, prior, diag, cfg)
    assert choice[4, 0, 2] == 2  # with it, the smooth hypothesis


def test_a_wrong_top1_peak_is_replaced_by_the_right_top2_when_the_other_views_agree():
    W = scene()
    wrong = W.copy()
    wrong[6, 0, 7] = W[6, 0, 0]  # the tail tip detected on the head in view 0
    peaks = np.stack([wrong, W + 0.3], -2)  # top-1 (the candidate), top-2 (right, 0.3 px off)
    value = np.broadcast_to(np.array([0.9, 0.4], np.float32), peaks.shape[:-1])
    hyp = hypothesis_set(wrong, peaks=peaks, peak_value=value)
    res = correct(hyp, reproject, limb_chains(PAIRS, BONES), prior_kind=False)
    assert res.decision[6, 0, 7] == JointState.CORRECTED and res.kind[6, 0, 7] == Kind.PEAK_LOW
    assert np.abs(res.W[6, 0, 7] - W[6, 0, 7]).max() < 0.5
    others = np.ones(res.decision.shape, bool)
    others[6, 0, 7] = False
    assert (res.decision[others] == JointState.ACCEPTED).all()
    assert np.allclose(res.W[others], wrong[others])
    assert res.cost[6, 0, 7] < 0.01 and not res.swapped.any()


def test_a_joint_with_no_consistent_hypothesis_is_rejected_or_taken_from_the_prior():
    W = scene()
    off = W.copy()
    off[3, 2, 5] += (30.0, -25.0)  # far from where the other views put it
    peaks = np.stack([off, off + (0, 20.0)], -2)  # both peaks wrong as well
    hyp = hypothesis_set(off, peaks=peaks, peak_value=np.full(peaks.shape[:-1], 0.8, np.float32))
    res = correct(hyp, reproject, prior_kind=False)
    assert res.decision[3, 2, 5] == JointState.REJECTED and np.array_equal(res.W[3, 2, 5], off[3, 2, 5])
    assert res.cost[3, 2, 5] > 0.1
    # every other joint is kept as it was; the same joint's other views may go with it (their
    # prediction leans on the wrong view), but none is moved
    others = np.ones(res.decision.shape, bool)
    others[3, :, 5] = False
    assert (res.decision[others] == JointState.ACCEPTED).all()
    assert (res.decision[3, :2, 5] != JointState.CORRECTED).all()
    # with the prior's prediction as a hypothesis, a sample the prior explains gets it
    res = correct(hyp, reproject, prior_kind=True)
    assert res.decision[3, 2, 5] == JointState.CORRECTED and res.kind[3, 2, 5] == Kind.PRIOR
    assert np.abs(res.W[3, 2, 5] - W[3, 2, 5]).max() < 0.5
    # the leave-one-out prediction of a joint does not see that joint
    loo = leave_one_out(reproject, off)
    assert np.abs(loo[3, 2, 5] - W[3, 2, 5]).max() < 0.01
