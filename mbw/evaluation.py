"""Accuracy of a labeled set against ground truth (synthetic scenes, benchmarks, ``mbw evaluate``).

All 2D errors are normalised by the ground-truth box diagonal of each sample; 3D errors are
Procrustes-aligned per frame, with one mirror choice for the whole sequence.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mbw.boxes import box_diagonal
from mbw.labels import LabelSet
from mbw.metrics import pa_mpjpe, pck, pck_auc


def sample_errors(W: np.ndarray, W_gt: np.ndarray) -> np.ndarray:
    """(N, V) worst joint error of each sample over its present joints, in box diagonals."""
    diag = box_diagonal(W_gt)  # (N, V)
    err = np.sqrt(((W - W_gt) ** 2).sum(-1)) / diag[..., None]  # (N, V, P)
    with np.errstate(all="ignore"):
        worst = np.nanmax(np.where(np.isfinite(err), err, -np.inf), -1)
    return np.where(np.isfinite(worst), worst, np.nan)


def evaluate_labels(labels: LabelSet, gt, tolerance: float = 0.05) -> dict[str, Any]:
    """Scalars for ``labels`` against ``gt`` (with ``W`` (N,V,P,2), optional ``S`` (N,P,3)).

    * ``pck_auc``: PCK AUC over thresholds 0-0.2 of the box diagonal, all samples (a missing
      or rejected prediction still counts: every sample has an output);
    * ``pck@0.05``, ``pck@0.1``;
    * ``accepted_precision``: fraction of accepted samples whose every present joint is within
      ``tolerance`` of the box diagonal; ``accepted_precision_pseudo``: the same, manual labels left
      out; ``accepted_pck_auc``;
    * ``pa_mpjpe``: PA-MPJPE of ``labels.S`` in the ground truth's units (when ``gt.S`` is known).
    """
    W_gt = np.asarray(gt.W, np.float64)[: labels.num_frames]
    W = labels.W.astype(np.float64)
    diag = box_diagonal(W_gt)
    out: dict[str, Any] = {
        "pck_auc": pck_auc(W, W_gt, diag),
        "pck@0.05": pck(W, W_gt, diag, 0.05),
        "pck@0.1": pck(W, W_gt, diag, 0.1),
    }
    acc = labels.accepted
    if acc.any():
        worst = sample_errors(W, W_gt)
        ok = np.nan_to_num(worst, nan=np.inf) <= tolerance
        out["accepted_precision"] = float(ok[acc].mean())
        pseudo = acc & ~labels.manual
        if pseudo.any():
            out["accepted_precision_pseudo"] = float(ok[pseudo].mean())
        out["accepted_pck_auc"] = pck_auc(W[acc], W_gt[acc], diag[acc])
    S_gt = getattr(gt, "S", None)
    if S_gt is not None and np.isfinite(labels.S).any():
        S_gt = np.asarray(S_gt, np.float64)[: labels.num_frames]
        frames = np.isfinite(labels.S).all((-1, -2))
        out["pa_mpjpe"] = pa_mpjpe(labels.S[frames].astype(np.float64), S_gt[frames])
    return out
