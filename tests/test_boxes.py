"""Boxes from keypoints (padding, minimum size, clipping, per-view sizes), temporal smoothing,
boxes over a sequence (completed over time or not) and the loop's boxes of a labeled set."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mbw.boxes import (
    BoxConfig,
    box_diagonal,
    boxes_from_keypoints,
    label_boxes,
    sequence_boxes,
    smooth_boxes,
    tight_boxes,
)


def test_padding_is_a_fraction_of_the_larger_side_on_every_side():
    W = np.array([[10.0, 20], [50, 40], [np.nan, np.nan]])  # extent 40 x 20
    np.testing.assert_allclose(boxes_from_keypoints(W, (200, 100), pad=0.1), [6, 16, 54, 44])
    np.testing.assert_allclose(boxes_from_keypoints(W, (200, 100), pad=0.0), [10, 20, 50, 40])


def test_clipping_min_size_and_missing_samples():
    W = np.full((2, 2, 3, 2), np.nan)
    W[0, 0] = [[1, 1], [30, 20], [15, 5]]
    W[0, 1, 0] = [100, 50]  # a single joint
    W[1, 0] = [[90, 70], [95, 78], [99, 79]]
    box = boxes_from_keypoints(W, [(100, 80), (120, 60)], pad=0.2, min_size=10)
    assert box.shape == (2, 2, 4)
    np.testing.assert_allclose(box[0, 0], [0, 0, 35.8, 25.8], atol=1e-4)  # pad 0.2 * 29 px; clipped at 0
    np.testing.assert_allclose(box[0, 1], [95, 45, 105, 55])  # min size about the joint
    assert box[1, 0, 2] == 100 and box[1, 0, 3] == 80  # clipped to view 0's 100x80 image
    assert np.isnan(box[1, 1]).all()


def test_image_size_must_broadcast():
    with pytest.raises(ValueError, match="image_size"):
        boxes_from_keypoints(np.zeros((4, 2, 3, 2)), [(10, 10), (10, 10), (10, 10)])


def test_smoothing_reduces_jitter_keeps_constants_and_fills_short_gaps():
    n = 40
    rng = np.random.default_rng(0)
    clean = np.stack([np.linspace(0, 20, n), np.full(n, 5), np.linspace(50, 70, n), np.full(n, 60)], -1)
    noisy = clean + rng.normal(0, 2, clean.shape)
    noisy[10:13] = np.nan  # short gap: filled
    noisy[25:35] = np.nan  # long gap: stays unknown
    box = noisy[:, None]  # (N, V=1, 4)
    sm = smooth_boxes(box, window=5)
    assert sm.shape == box.shape
    assert np.isfinite(sm[10:13]).all() and np.isnan(sm[25:35]).all()
    ok = np.isfinite(noisy[:, 0])
    assert np.abs(sm[ok, 0] - clean[ok]).mean() < 0.7 * np.abs(noisy[ok] - clean[ok]).mean()
    const = np.tile([[1.0, 2, 3, 4]], (7, 1))
    np.testing.assert_allclose(smooth_boxes(const, window=3), const)
    np.testing.assert_allclose(smooth_boxes(noisy, window=1, max_gap=0)[ok], noisy[ok], rtol=1e-6)


def test_tight_boxes_ignore_missing_joints():
    W = np.array([[[1.0, 2.0], [np.nan, np.nan], [5.0, -1.0]], [[np.nan, np.nan]] * 3])
    box = tight_boxes(W)
    assert np.allclose(box[0], [1, -1, 5, 2]) and np.isnan(box[1]).all()


def test_box_diagonal_masks_missing_joints_and_empty_samples() -> None:
    W = torch.tensor([[[0.0, 0.0], [3.0, 4.0], [float("nan"), 0.0]],
                      [[1.0, 1.0], [100.0, 100.0], [2.0, 1.0]]])
    assert torch.allclose(box_diagonal(W), torch.tensor([5.0, 99.0 * math.sqrt(2)]))
    mask = torch.tensor([[True, True, False], [True, False, True]])
    assert torch.allclose(box_diagonal(W, mask), torch.tensor([5.0, 1.0]))
    assert torch.isnan(box_diagonal(W, torch.zeros(2, 3, dtype=torch.bool))).all()


def test_box_diagonal_is_the_same_for_numpy_and_torch_and_differentiable() -> None:
    rng = np.random.default_rng(0)
    W = rng.normal(size=(5, 2, 6, 2)) * 30
    W[0, 1] = np.nan  # a sample without joints
    W[1, 0, 2:] = np.nan  # a sample with two
    W[2, 1, 1:] = np.nan  # a single joint: diagonal 0
    d_np = box_diagonal(W)
    Wt = torch.tensor(W, dtype=torch.float64, requires_grad=True)
    d_t = box_diagonal(Wt)
    np.testing.assert_allclose(d_t.detach().numpy(), d_np, equal_nan=True)
    assert np.isnan(d_np[0, 1]) and d_np[2, 1] == 0
    torch.nansum(d_t).backward()
    assert torch.isfinite(Wt.grad).all()
    np.testing.assert_allclose(tight_boxes(Wt).detach().numpy(), tight_boxes(W), equal_nan=True)


def test_boxes_interpolate_between_known_frames_and_grow():
    n, p = 11, 4
    W = np.full((n, 1, p, 2), np.nan, np.float32)
    W[0, 0] = [[10, 10], [20, 10], [10, 20], [20, 20]]
    W[10, 0] = W[0, 0] + 40
    box = sequence_boxes(W, [(100, 80)], pad=0.0, window=1, grow=1.0)
    np.testing.assert_allclose(box[0, 0], [10, 10, 20, 20], atol=1e-4)
    np.testing.assert_allclose(box[5, 0], [30, 30, 40, 40], atol=1e-4)  # half way
    grown = sequence_boxes(W, [(100, 80)], pad=0.0, window=1, grow=2.0)
    np.testing.assert_allclose(grown[5, 0], [25, 25, 45, 45], atol=1e-4)
    np.testing.assert_allclose(grown[0, 0], [10, 10, 20, 20], atol=1e-4)  # known boxes unchanged


def test_boxes_clip_and_fall_back_to_the_whole_image():
    W = np.full((3, 2, 2, 2), np.nan, np.float32)
    W[1, 0] = [[-5, -5], [50, 50]]
    box = sequence_boxes(W, [(40, 30), (64, 48)], pad=0.0, window=1)
    assert box[:, 0].min() >= 0 and box[:, 0, 2].max() <= 40 and box[:, 0, 3].max() <= 30
    np.testing.assert_array_equal(box[:, 1], np.tile([0, 0, 64, 48], (3, 1)))


def test_sequence_boxes_without_completion_are_the_padded_smoothed_boxes_of_each_sample():
    rng = np.random.default_rng(0)
    W = rng.uniform(10, 90, (12, 2, 5, 2)).astype(np.float32)
    W[3:5, 0] = np.nan  # a two-frame gap in view 0: filled by the smoothing
    W[:, 1, :, :] = np.where(np.arange(12)[:, None, None] < 9, W[:, 1], np.nan)  # view 1 ends early
    sizes = [(100, 80), (96, 96)]
    got = sequence_boxes(W, sizes, pad=0.1, window=5, grow=None)
    ref = smooth_boxes(boxes_from_keypoints(W, np.array(sizes, np.float64), pad=0.1), window=5)
    np.testing.assert_array_equal(got, ref)
    assert np.isnan(got[9:, 1]).all()  # not completed
    assert np.isfinite(sequence_boxes(W, sizes, pad=0.1, window=5)).all()  # completed


def test_label_boxes_take_the_labels_where_accepted_and_the_candidates_elsewhere_with_their_padding():
    W = np.zeros((2, 1, 2, 2), np.float32)
    W[:, 0] = [[20, 20], [40, 40]]
    cand = W + 10
    accepted = np.array([[True], [False]])
    config = BoxConfig(pad=0.5, pad_detections=0.0, smooth=1)
    box = label_boxes(W, accepted, cand, [(100, 100)], config, detections=False)
    np.testing.assert_allclose(box[:, 0], [[10, 10, 50, 50], [20, 20, 60, 60]])
    box = label_boxes(W, accepted, cand, [(100, 100)], config, detections=True)
    np.testing.assert_allclose(box[:, 0], [[20, 20, 40, 40], [30, 30, 50, 50]])
