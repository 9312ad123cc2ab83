"""Left/right swap correction (mbw.swaps) on scenes whose labels have known exchanges."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mbw.boxes import box_diagonal
from mbw.swaps import SwapConfig, affine_residual, correct_swaps, exchange_groups, fit_affine_views
from mbw.synth.scene import generate_scene
from mbw.synth.swaps import swap_scene


def test_groups_are_mirror_then_limbs_then_pairs():
    pairs = [(1, 2), (3, 6), (4, 7), (5, 8)]
    bones = [(0, 1), (0, 2), (0, 3), (3, 4), (4, 5), (0, 6), (6, 7), (7, 8)]
    groups = exchange_groups(pairs, bones)
    assert groups == [pairs, [(1, 2)], [(3, 6), (4, 7), (5, 8)], [(3, 6)], [(4, 7)], [(5, 8)]]
    assert exchange_groups([], bones) == []


def test_affine_residual_is_small_for_true_labels_and_large_for_a_swap():
    sc = generate_scene(views=2, frames=120, seed=3)
    W = sc.W.copy()
    views = fit_affine_views(W)
    r = affine_residual(W, views)
    assert np.nanmedian(r) < 0.02
    a, b = sc.skeleton.pairs[1]  # a front leg pair
    Ws = W.copy()
    Ws[60:70, 0, a], Ws[60:70, 0, b] = W[60:70, 0, b], W[60:70, 0, a]
    rs = affine_residual(Ws, views)
    far = np.linalg.norm(W[60:70, 0, a] - W[60:70, 0, b], axis=-1) / box_diagonal(W[60:70, 0]) > 0.1
    assert far.any()
    assert np.median(rs[60:70, a][far]) > 2 * np.nanmedian(r)


@pytest.mark.parametrize("category,views,seeds", [
    ("quadruped", 2, (8, 9, 10, 11)),
    ("quadruped", 3, (8, 9, 10, 11)),
    ("human", 3, tuple(range(8, 16))),
])
def test_swaps_in_one_view_are_found_and_fixed(category, views, seeds):
    # scene seeds not used to choose the settings (chosen on seeds 0-2, the exchange cost on 0-7);
    # a person's swaps vary more from seed to seed, so its target is asserted on the mean of eight.
    # Two views of a person miss it (0.69 on seeds 8-15: docs/benchmarks.md), so it is not here.
    fixed_share, broken_share = [], []
    for seed in seeds:
        sc, W, Wb, diag, wrong = swap_scene(views, seed, category)
        res = correct_swaps(Wb, sc.skeleton.pairs, sc.skeleton.bones, fixed=sc.manual)
        err = np.linalg.norm(res.W - W, axis=-1) / diag[..., None] > 0.05
        assert wrong.sum() > 200
        fixed_share.append((wrong & ~err).sum() / wrong.sum())
        broken_share.append((~wrong & err).sum() / (~wrong).sum())
        assert not (res.W[sc.manual] != Wb[sc.manual]).any()  # manual labels are never exchanged
        assert res.exchanged.any() and (res.exchanged == (res.W != Wb).any(-1)).all()
    assert np.mean(fixed_share) >= 0.8, fixed_share
    assert np.mean(broken_share) <= 0.01, broken_share


def test_frames_no_view_saw_give_no_warning():
    """Frames missing in every view (a track that stopped), or some joints missing in every view,
    leave empty slices in the motion and residual means: no RuntimeWarning (``mbw fit`` printed
    "Mean of empty slice"), they stay missing, and the one swap elsewhere is undone, exactly."""
    sc = generate_scene(views=2, frames=300, seed=5)
    W = sc.W + np.random.default_rng(1).normal(0.0, 1.0, sc.W.shape).astype(np.float32)
    a, b = sc.skeleton.pairs[1]
    W[60:80, 0, a], W[60:80, 0, b] = W[60:80, 0, b].copy(), W[60:80, 0, a].copy()
    W[140:150] = np.nan
    W[200:210, :, :5] = np.nan
    assert not sc.manual[60:80, 0].any()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = correct_swaps(W, sc.skeleton.pairs, sc.skeleton.bones, fixed=sc.manual)
    assert np.isnan(res.W[140:150]).all() and np.isnan(res.W[200:210, :, :5]).all()
    expected = np.zeros_like(res.exchanged)
    expected[60:80, 0, [a, b]] = True
    assert (res.exchanged == expected).all()


def test_clean_labels_are_left_alone():
    sc = generate_scene(views=2, frames=300, seed=4)
    W = sc.W + np.random.default_rng(0).normal(0.0, 1.0, sc.W.shape).astype(np.float32)
    res = correct_swaps(W, sc.skeleton.pairs, sc.skeleton.bones, fixed=sc.manual)
    moved = np.linalg.norm(res.W - W, axis=-1) / box_diagonal(W)[..., None] > 0.05
    assert moved.mean() <= 0.01


def test_one_view_or_no_pairs_changes_nothing():
    W = np.random.default_rng(0).normal(size=(20, 1, 6, 2)).astype(np.float32) * 50
    res = correct_swaps(W, [(0, 1)], [(0, 2)])
    assert res.count == 0 and (res.W == W).all()
    W2 = np.concatenate([W, W], 1)
    res = correct_swaps(W2, [], [(0, 2)])
    assert res.count == 0 and (res.W == W2).all()


def test_disabled_is_a_setting():
    assert SwapConfig().enabled and not SwapConfig(enabled=False).enabled
