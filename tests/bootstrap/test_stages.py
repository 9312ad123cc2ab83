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
