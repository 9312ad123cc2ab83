"""Stage functions of the bootstrap loop: the pass-through filter, the swap stage."""

from __future__ import annotations

import numpy as np

from mbw.filters import PassThroughFilter


def test_pass_through_filter_accepts_samples_with_enough_joints():
    W = np.zeros((2, 1, 4, 2), np.float32)
    W[1, 0, :3] = np.nan
    res = PassThroughFilter(0.5).fit(W, np.ones((2, 1), bool)).score(W)
    assert res.accept.tolist() == [[True], [False]]
    np.testing.assert_array_equal(res.W_hat, W)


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
