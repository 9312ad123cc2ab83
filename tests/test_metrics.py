"""Tests for mbw.metrics against hand-worked cases."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from mbw.boxes import box_diagonal
from mbw.metrics import (
    average_precision,
    best_mirror,
    bone_length,
    median_spread,
    mpjpe,
    pa_mpjpe,
    pck,
    pck_auc,
    precision_recall_curve,
    procrustes_align,
)

SQUARE = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])  # box diagonal 14.142
# errors 0, 1, 2 and 5 pixels
PRED = SQUARE + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 4.0]])


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def test_box_diagonal_and_bone_length() -> None:
    assert box_diagonal(SQUARE) == pytest.approx(math.sqrt(200))
    W = np.stack([SQUARE, SQUARE * 2, np.full_like(SQUARE, np.nan)])
    W[1, 2] = np.nan  # box of the remaining joints (0,0),(20,0),(0,20) is still 20 x 20
    d = box_diagonal(W)
    assert d[0] == pytest.approx(math.sqrt(200)) and d[1] == pytest.approx(math.sqrt(800))
    assert np.isnan(d[2])
    mask = np.array([True, True, False, False])
    assert box_diagonal(SQUARE, mask) == pytest.approx(10.0)
    assert bone_length(PRED, (0, 3)) == pytest.approx(math.hypot(3, 14))


def test_pck_four_joints_hand_worked() -> None:
    diag = box_diagonal(SQUARE)
    # threshold 0.05 -> 0.71 px: joint 0; 0.1 -> 1.41 px: joints 0,1; 0.2 -> 2.83 px: 0,1,2
    assert pck(PRED, SQUARE, diag, 0.1) == pytest.approx(0.5)
    np.testing.assert_allclose(pck(PRED, SQUARE, diag, [0.05, 0.1, 0.2, 0.4]), [0.25, 0.5, 0.75, 1.0])
    # raw pixels when no normaliser is given
    assert pck(PRED, SQUARE, None, 2.0) == pytest.approx(0.75)
    # the mask removes joint 3 from the count
    mask = np.array([True, True, True, False])
    assert pck(PRED, SQUARE, diag, 0.2, mask=mask) == pytest.approx(1.0)


def test_pck_missing_prediction_is_a_miss_and_missing_gt_is_skipped() -> None:
    pred = PRED.copy()
    pred[0] = np.nan  # a missing prediction where ground truth exists
    gt = SQUARE.copy()
    gt[3] = np.nan  # no ground truth: not counted
    assert pck(pred, gt, 100.0, 0.5) == pytest.approx(2 / 3)


def test_pck_per_joint_and_batched() -> None:
    pred = np.stack([PRED, SQUARE])  # second sample is perfect
    gt = np.stack([SQUARE, SQUARE])
    diag = box_diagonal(gt)  # (2,)
    np.testing.assert_allclose(pck(pred, gt, diag, 0.1, per_joint=True), [1.0, 1.0, 0.5, 0.5])
    out = pck(pred, gt, diag, [0.1, 0.2], per_joint=True)
    assert out.shape == (2, 4)
    np.testing.assert_allclose(out[1], [1.0, 1.0, 1.0, 0.5])
    # a sample with an unusable normaliser is left out
    assert pck(pred, gt, np.array([np.nan, 1.0]), 0.01) == pytest.approx(1.0)


def test_pck_auc_hand_worked() -> None:
    diag = box_diagonal(SQUARE)
    # PCK at 0, 0.1, 0.2 is 0.25, 0.5, 0.75 -> trapezoid area 0.1 over a range of 0.2
    assert pck_auc(PRED, SQUARE, diag, [0.0, 0.1, 0.2]) == pytest.approx(0.5)
    assert pck_auc(SQUARE, SQUARE, diag) == pytest.approx(1.0)
    per_joint = pck_auc(PRED, SQUARE, diag, [0.0, 0.1, 0.2], per_joint=True)
    np.testing.assert_allclose(per_joint, [1.0, 0.75, 0.25, 0.0])
    with pytest.raises(ValueError):
        pck_auc(PRED, SQUARE, diag, [0.2, 0.1])


def test_mpjpe_hand_worked() -> None:
    gt = np.zeros((2, 3, 3))
    pred = gt + np.array([3.0, 4.0, 0.0])
    assert mpjpe(pred, gt) == pytest.approx(5.0)
    pred[0, 0] = [0.0, 0.0, 10.0]
    pred[1, 2] = np.nan  # not counted
    assert mpjpe(pred, gt) == pytest.approx((10 + 5 * 4) / 5)
    np.testing.assert_allclose(mpjpe(pred, gt, per_joint=True), [7.5, 5.0, 5.0])
    np.testing.assert_allclose(mpjpe(pred, gt, per_frame=True), [(10 + 5 + 5) / 3, 5.0])
    pred[1] = np.nan
    assert np.isnan(mpjpe(pred, gt, per_frame=True)[1])


def _shapes(N: int = 6, P: int = 10, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(N, P, 3))


def test_pa_mpjpe_zero_for_rotated_scaled_copy() -> None:
    gt = _shapes()
    R = _rot(np.array([0.3, -1.0, 0.5]), 1.1)
    pred = 3.0 * gt @ R.T + np.array([5.0, -2.0, 1.0])
    assert pa_mpjpe(pred, gt) == pytest.approx(0.0, abs=1e-9)
    assert mpjpe(pred, gt) > 1.0
    aligned = procrustes_align(pred, gt)
    np.testing.assert_allclose(aligned, gt, atol=1e-9)


def test_pa_mpjpe_mirror_chosen_once_for_the_sequence() -> None:
    gt = _shapes(seed=1)
    mirrored = gt * np.array([1.0, 1.0, -1.0])
    R = _rot(np.array([1.0, 1.0, 0.0]), 0.7)
    pred = mirrored @ R.T  # a rotated mirror image: no proper rotation fixes it
    assert pa_mpjpe(pred, gt, choose_mirror=False) > 0.1
    assert pa_mpjpe(pred, gt, choose_mirror=True) == pytest.approx(0.0, abs=1e-9)
    _, flipped = best_mirror(pred, gt)
    assert flipped
    _, flipped = best_mirror(gt, gt)
    assert not flipped
    # half the frames mirrored: one global choice cannot fix both halves
    mixed = gt.copy()
    mixed[:3] = mirrored[:3]
    per_frame = pa_mpjpe(mixed, gt, per_frame=True)
    assert per_frame.shape == (6,)
    assert (per_frame[:3] < 1e-9).all() != (per_frame[3:] < 1e-9).all()
    assert pa_mpjpe(mixed, gt) > 0.05


def test_procrustes_align_never_reflects() -> None:
    gt = _shapes(seed=2)
    pred = gt * np.array([1.0, 1.0, -1.0])
    aligned = procrustes_align(pred, gt)
    # a proper rotation cannot undo a mirror; with reflection allowed it can
    assert np.abs(aligned - gt).max() > 0.1
    np.testing.assert_allclose(procrustes_align(pred, gt, reflection=True), gt, atol=1e-9)


def test_pa_mpjpe_masks_and_few_joints() -> None:
    gt = _shapes(N=2, P=6, seed=3)
    pred = gt.copy()
    pred[0, 0] += 100.0  # an outlier hidden by the mask
    mask = np.ones((2, 6), dtype=bool)
    mask[0, 0] = False
    assert pa_mpjpe(pred, gt, mask) == pytest.approx(0.0, abs=1e-9)
    gt2 = gt.copy()
    gt2[1, 2:] = np.nan  # frame 1 keeps 2 joints: cannot be aligned, left out
    per_frame = pa_mpjpe(pred, gt2, mask, per_frame=True)
    assert np.isnan(per_frame[1]) and per_frame[0] == pytest.approx(0.0, abs=1e-9)


def test_average_precision_perfect_reversed_and_ties() -> None:
    labels = np.array([True, True, False, False])
    assert average_precision(np.array([4.0, 3.0, 2.0, 1.0]), labels) == pytest.approx(1.0)
    # reversed: outliers found at ranks 3 and 4 -> 0.5 * 1/3 + 0.5 * 2/4
    assert average_precision(np.array([1.0, 2.0, 3.0, 4.0]), labels) == pytest.approx(5 / 12)
    assert average_precision(np.ones(4), labels) == pytest.approx(0.5)
    assert np.isnan(average_precision(np.array([1.0, 2.0]), np.array([False, False])))


def test_precision_recall_curve_hand_worked() -> None:
    scores = np.array([0.9, 0.8, 0.8, 0.1, np.nan])
    labels = np.array([True, False, True, False, True])  # the NaN score is left out
    precision, recall, thresholds = precision_recall_curve(scores, labels)
    np.testing.assert_allclose(thresholds, [0.9, 0.8, 0.1])
    np.testing.assert_allclose(precision, [1.0, 2 / 3, 0.5])
    np.testing.assert_allclose(recall, [0.5, 1.0, 1.0])
    assert average_precision(scores, labels) == pytest.approx(0.5 + 0.5 * 2 / 3)


def test_median_spread_skips_frames_without_3d_quietly() -> None:
    S = np.zeros((3, 4, 3))
    S[:, :, 0] = [0.0, 2.0, 4.0, 6.0]  # distances to the centroid 3, 1, 1, 3: median 2
    S[1] = np.nan  # a frame the prior had no 3D for
    S[2, 0] = np.nan  # and a missing joint: centroid of the rest (4), distances 2, 0, 2
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        assert median_spread(S) == 2.0
        assert math.isnan(median_spread(np.full((2, 4, 3), np.nan)))
