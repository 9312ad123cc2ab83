"""Swap scenes (mbw.synth.swaps): known left/right exchanges in one view, never on manual frames."""

from __future__ import annotations

import numpy as np

from mbw.synth.swaps import swap_scene


def test_swap_scene_exchanges_pairs_in_one_view_off_the_manual_frames():
    sc, W, Wb, diag, wrong = swap_scene(2, 0)
    assert W.shape == Wb.shape == sc.W.shape and diag.shape == W.shape[:2] and wrong.shape == W.shape[:3]
    moved = (Wb != W).any(-1)  # (N, V, P)
    assert moved.any() and not moved[sc.manual].any()
    pairs = np.asarray(sc.skeleton.pairs)
    for a, b in pairs:  # an exchange moves both twins onto each other's places
        swapped = moved[..., a] & moved[..., b]
        assert np.array_equal(Wb[..., a, :][swapped], W[..., b, :][swapped])
    assert not moved[..., np.setdiff1d(np.arange(W.shape[2]), pairs.ravel())].any()
    assert np.array_equal(wrong, np.linalg.norm(Wb - W, axis=-1) / diag[..., None] > 0.05)
    assert (wrong <= moved).all() and wrong.sum() > 100
    again = swap_scene(2, 0)
    assert all(np.array_equal(x, y) for x, y in zip(again[1:], (W, Wb, diag, wrong), strict=True))
    assert not np.array_equal(swap_scene(2, 1).W_swapped, Wb)
