"""Evaluation metrics in numpy: PCK and its AUC, MPJPE, PA-MPJPE, outlier-detection AP.

Conventions:

* keypoints are arrays ``(..., P, D)`` (D = 2 for pixels, 3 for 3D) with NaN where missing;
  masks are boolean ``(..., P)``, ``True`` where the joint counts;
* 2D accuracy (PCK): the ground truth decides which joints count (``isfinite(gt)`` and the
  mask); a prediction that is NaN where the ground truth exists counts as a miss;
* 3D errors (MPJPE, PA-MPJPE): joints count where both prediction and ground truth are
  finite; means are over all counted joints (frames with more joints weigh more);
* outlier detection: ``scores`` high = outlier, ``labels`` ``True`` = outlier; NaN scores are
  left out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from mbw.geometry import procrustes
from mbw.nanstats import nanmean

__all__ = [
    "average_precision",
    "best_mirror",
    "bone_length",
    "mpjpe",
    "pa_mpjpe",
    "pck",
    "pck_auc",
    "precision_recall_curve",
    "procrustes_align",
]

MIRROR = np.array([1.0, 1.0, -1.0])  # z -> -z


def _mask(x: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    m = np.isfinite(x).all(-1)
    if mask is not None:
        m = m & np.asarray(mask, dtype=bool)
    return m


# --------------------------------------------------------------------------- normalisers


def bone_length(X: np.ndarray, bone: tuple[int, int]) -> np.ndarray:
    """Length of one reference bone (joint index pair): X (..., P, D) -> (...), NaN if missing."""
    a, b = bone
    X = np.asarray(X, dtype=np.float64)
    return np.sqrt(((X[..., a, :] - X[..., b, :]) ** 2).sum(-1))


def median_bone_length(S: np.ndarray, bones: tuple[tuple[int, int], ...] | list[tuple[int, int]]) -> float:
    """The median over frames and bones of the bone lengths of ``S`` (N, P, 3) (NaN: none)."""
    S = np.asarray(S, np.float64)
    if not len(bones) or not np.isfinite(S).any():
        return float("nan")
    a, b = np.asarray(bones).T
    length = np.linalg.norm(S[:, a] - S[:, b], axis=-1)
    return float(np.nanmedian(length)) if np.isfinite(length).any() else float("nan")


def median_spread(S: np.ndarray) -> float:
    """The median over frames and joints of a joint's distance to its frame's centroid, ``S``
    (N, P, 3) (NaN: none)."""
    S = np.asarray(S, np.float64)
    ok = np.isfinite(S).all(-1)
    if not ok.any():
        return float("nan")
    centre = nanmean(np.where(ok[..., None], S, np.nan), -2, keepdims=True)  # NaN: a frame without 3D
    return float(np.nanmedian(np.linalg.norm(S - centre, axis=-1)[ok]))


# --------------------------------------------------------------------------- PCK


def _normalised_errors(
    pred: np.ndarray, gt: np.ndarray, norm: np.ndarray | float | None, mask: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """Errors divided by the per-sample normaliser (..., P) and the mask of counted joints."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"pred {pred.shape} and gt {gt.shape} differ in shape")
    m = _mask(gt, mask)  # (..., P)
    n = np.ones(gt.shape[:-2]) if norm is None else np.asarray(norm, np.float64)
    n = np.broadcast_to(n, gt.shape[:-2])  # (...)
    ok_norm = np.isfinite(n) & (n > 0)
    m = m & ok_norm[..., None]
    err = np.sqrt(((pred - gt) ** 2).sum(-1)) / np.where(ok_norm, n, 1.0)[..., None]
    err = np.where(np.isfinite(err), err, np.inf)  # missing prediction: a miss
    return err, m


def pck(
    pred: np.ndarray,
    gt: np.ndarray,
    norm: np.ndarray | float | None = None,
    thresholds: float | Sequence[float] | np.ndarray = 0.1,
    mask: np.ndarray | None = None,
    per_joint: bool = False,
) -> float | np.ndarray:
    """Percentage of correct keypoints (as a fraction in [0, 1]).

    pred, gt (..., P, D); norm (...) per-sample normaliser (e.g. :func:`box_diagonal` of the
    ground truth, or :func:`bone_length`), a scalar, or None for raw units; a joint is correct
    when ``|pred - gt| <= threshold * norm``. Samples whose normaliser is not finite or not
    positive are left out. Returns a float for one threshold and (T,) for several; with
    ``per_joint`` (P,) or (T, P) (NaN for a joint that never counts).
    """
    err, m = _normalised_errors(pred, gt, norm, mask)
    thr = np.asarray(thresholds, dtype=np.float64)
    t = thr.reshape(-1)
    hit = (err[None] <= t.reshape((-1,) + (1,) * err.ndim)) & m[None]  # (T, ..., P)
    if per_joint:
        with np.errstate(invalid="ignore", divide="ignore"):
            out = hit.sum(tuple(range(1, hit.ndim - 1))) / m.sum(tuple(range(m.ndim - 1)))
        return out[0] if thr.ndim == 0 else out  # (P,) or (T, P)
    total = m.sum()
    out = hit.sum(tuple(range(1, hit.ndim))) / total if total else np.full(len(t), np.nan)
    return float(out[0]) if thr.ndim == 0 else out


def pck_auc(
    pred: np.ndarray,
    gt: np.ndarray,
    norm: np.ndarray | float | None = None,
    thresholds: Sequence[float] | np.ndarray | None = None,
    mask: np.ndarray | None = None,
    per_joint: bool = False,
) -> float | np.ndarray:
    """Area under the PCK curve over ``thresholds``, divided by their range (so in [0, 1]).

    ``thresholds`` defaults to 0, 0.01, ..., 0.2 (fractions of ``norm``). Trapezoidal rule.
    """
    t = np.linspace(0.0, 0.2, 21) if thresholds is None else np.asarray(thresholds, np.float64)
    if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("thresholds must be an increasing sequence of at least two values")
    curve = np.asarray(pck(pred, gt, norm, t, mask, per_joint=per_joint))  # (T,) or (T, P)
    dt = np.diff(t).reshape((-1,) + (1,) * (curve.ndim - 1))
    area = (0.5 * (curve[1:] + curve[:-1]) * dt).sum(0) / (t[-1] - t[0])
    return area if per_joint else float(area)


# --------------------------------------------------------------------------- 3D errors


def mpjpe(
    pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None, per_joint: bool = False,
    per_frame: bool = False,
) -> float | np.ndarray:
    """Mean per-joint position error over joints finite in both (and in ``mask``), without any
    alignment (:func:`pa_mpjpe` aligns first and then calls this).

    pred, gt (..., P, D) -> float, or (P,) with ``per_joint``, or (...,) per frame with
    ``per_frame`` (NaN where a frame has no joint counted).
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    m = _mask(gt, mask) & np.isfinite(pred).all(-1)
    err = np.where(m, np.sqrt(((np.nan_to_num(pred) - np.nan_to_num(gt)) ** 2).sum(-1)), 0.0)
    if per_joint or per_frame:
        axes = tuple(range(err.ndim - 1)) if per_joint else -1
        with np.errstate(invalid="ignore", divide="ignore"):
            return err.sum(axes) / m.sum(axes)
    return float(err.sum() / m.sum()) if m.any() else float("nan")


def procrustes_align(
    pred: np.ndarray,
    gt: np.ndarray,
    mask: np.ndarray | None = None,
    scale: bool = True,
    reflection: bool = False,
) -> np.ndarray:
    """Per-frame similarity alignment of pred onto gt: (N, P, D) -> aligned pred (N, P, D).

    Fitted on joints finite in both (and in ``mask``); proper rotation unless ``reflection``.
    Frames with fewer than D joints are NaN. The numpy face of :func:`mbw.geometry.procrustes`.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    m = _mask(gt, mask) & np.isfinite(pred).all(-1)  # (N, P)
    aligned, *_ = procrustes(torch.from_numpy(pred), torch.from_numpy(gt), torch.from_numpy(m), scale=scale,
                             reflection=reflection)
    out = aligned.numpy()
    out[m.sum(-1) < pred.shape[-1]] = np.nan  # too few joints to fix a similarity
    return out


def best_mirror(
    pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, bool]:
    """The better of ``pred`` and its mirror image (z -> -z) for the whole sequence.

    pred, gt (N, P, 3). Compares the PA-MPJPE of both (one choice for all frames, never per
    frame) and returns ``(pred or mirrored pred, mirrored)``.
    """
    pred = np.asarray(pred, dtype=np.float64)
    a = mpjpe(procrustes_align(pred, gt, mask), gt, mask)
    b = mpjpe(procrustes_align(pred * MIRROR, gt, mask), gt, mask)
    return (pred * MIRROR, True) if b < a else (pred, False)


def pa_mpjpe(
    pred: np.ndarray,
    gt: np.ndarray,
    mask: np.ndarray | None = None,
    choose_mirror: bool = True,
    per_frame: bool = False,
) -> float | np.ndarray:
    """Procrustes-aligned MPJPE: per-frame similarity alignment with a proper rotation.

    pred, gt (N, P, 3). With ``choose_mirror`` the predictions or their mirror image (z -> -z)
    are used, chosen once for the whole sequence (see :func:`best_mirror`); weak-perspective
    shapes are only defined up to that one mirror. Returns the mean over counted joints, or
    the per-frame means (N,) with ``per_frame`` (NaN for frames with fewer than 3 joints).
    """
    pred = np.asarray(pred, dtype=np.float64)
    if pred.ndim != 3:
        raise ValueError(f"pred must be (N, P, 3), got {pred.shape}")
    if choose_mirror:
        pred, _ = best_mirror(pred, gt, mask)
    return mpjpe(procrustes_align(pred, gt, mask), gt, mask, per_frame=per_frame)


# --------------------------------------------------------------------------- outlier detection


def _clean_scores(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels, dtype=bool).reshape(-1)
    if s.shape != y.shape:
        raise ValueError(f"scores ({s.size}) and labels ({y.size}) differ in size")
    keep = ~np.isnan(s)
    return s[keep], y[keep]


def precision_recall_curve(
    scores: np.ndarray, labels: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Precision and recall of "outlier if score >= threshold" at every distinct score.

    Returns ``(precision (K,), recall (K,), thresholds (K,))`` with thresholds decreasing (so
    recall increases). Recall is NaN when there is no outlier at all.
    """
    s, y = _clean_scores(scores, labels)
    order = np.argsort(-s, kind="mergesort")
    s, y = s[order], y[order]
    last = np.r_[np.nonzero(np.diff(s))[0], len(s) - 1] if len(s) else np.zeros(0, int)
    tp = np.cumsum(y)[last].astype(np.float64)
    fp = (last + 1) - tp
    n_pos = y.sum()
    precision = tp / (tp + fp)
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = tp / n_pos
    return precision, recall, s[last]


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """Average precision of ranking outliers first: ``sum_k (R_k - R_{k-1}) P_k``.

    1.0 for a perfect ranking; equals the outlier fraction for a random one in expectation;
    NaN when there is no outlier. Tied scores form one step (no interpolation).
    """
    precision, recall, _ = precision_recall_curve(scores, labels)
    if len(recall) == 0 or not np.isfinite(recall[-1]):
        return float("nan")
    return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


