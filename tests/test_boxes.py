"""Boxes from keypoints (padding, minimum size, clipping, per-view sizes) and temporal smoothing."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mbw.boxes import box_diagonal, boxes_from_keypoints, smooth_boxes, tight_boxes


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
