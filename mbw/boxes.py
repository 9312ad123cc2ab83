"""Boxes per (frame, view) from 2D keypoints, and their temporal smoothing.

A box is ``x0, y0, x1, y1`` in full-image pixels, NaN where unknown. From flow candidates the
box is the keypoints' extent grown by ``pad`` times its larger side on every side (the MBW
appendix pads the candidate boxes so that a detector crop keeps the whole animal); from denoised
detections it is recomputed with ``pad=0``. Boxes are clipped to the image and never smaller
than ``min_size`` pixels per side (a single joint still gives a box).

The one home of boxes from keypoints: :func:`tight_boxes` (the extent of the present joints),
:func:`boxes_from_keypoints` (padded and clipped), :func:`box_diagonal` (the normaliser of every
error in box-diagonal units, for numpy arrays and torch tensors alike).
"""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType
from typing import Any

import numpy as np

#: default padding of boxes from flow candidates, as a fraction of the larger side, per side
CANDIDATE_PAD = 0.1


def _sizes(image_size: tuple[int, int] | Sequence | np.ndarray, lead: tuple[int, ...]) -> np.ndarray:
    """Broadcast (width, height) or per-view (V, 2) sizes against the leading shape -> (*lead, 2)."""
    sz = np.asarray(image_size, np.float64)
    try:
        return np.broadcast_to(sz, (*lead, 2))
    except ValueError:
        raise ValueError(
            f"image_size must be (width, height) or one per view (V, 2); got shape {sz.shape} "
            f"for keypoints with leading shape {lead}"
        ) from None


def tight_boxes(W: Any, mask: Any = None) -> Any:
    """Boxes (..., 4) x0, y0, x1, y1 around the present joints of ``W`` (..., P, 2); NaN where no
    joint is present. ``mask`` (..., P) says which joints are present (default: finite ones).
    numpy in, float64 numpy out; a torch tensor in, a tensor of its dtype out (differentiable)."""
    torch_in = type(W).__module__.startswith("torch")
    xp: ModuleType  # numpy or torch: the same calls on either
    if torch_in:
        import torch

        xp, fill = torch, torch.finfo(W.dtype).max  # not inf: keeps gradients finite
    else:
        xp, W, fill = np, np.asarray(W, np.float64), np.inf
    if mask is None:
        mask = xp.isfinite(W).all(-1)
    m = mask[..., None]
    lo = xp.amin(xp.where(m, W, fill), -2)  # (..., 2)
    hi = xp.amax(xp.where(m, W, -fill), -2)
    box = xp.concatenate([lo, hi], -1)
    return xp.where(mask.any(-1)[..., None], box, float("nan"))


def box_diagonal(W: Any, mask: Any = None) -> Any:
    """Diagonal of the tight box around the present joints: W (..., P, 2) -> (...); NaN where no
    joint is present, 0 for a single joint. numpy (float64) or torch (differentiable) alike."""
    box = tight_boxes(W, mask)
    d = box[..., 2:] - box[..., :2]
    if type(W).__module__.startswith("torch"):
        return d.norm(dim=-1)
    return np.sqrt((d**2).sum(-1))


def boxes_from_keypoints(
    W: np.ndarray,
    image_size: tuple[int, int] | Sequence | np.ndarray,
    pad: float = CANDIDATE_PAD,
    min_size: float = 8.0,
) -> np.ndarray:
    """Boxes (..., 4) from keypoints ``W`` (..., P, 2) (NaN joints ignored).

    ``image_size`` is (width, height) or per view (V, 2) when ``W`` is (N, V, P, 2). ``pad`` is
    the fraction of the keypoints' larger extent added on each side; boxes are at least
    ``min_size`` pixels per side (grown about their centre), then clipped to
    ``[0, width] x [0, height]``. Samples with no finite joint give NaN.
    """
    W = np.asarray(W, np.float64)
    if W.ndim < 2 or W.shape[-1] != 2:
        raise ValueError(f"W must be (..., P, 2), got {W.shape}")
    lead = W.shape[:-2]
    sizes = _sizes(image_size, lead)
    tight = tight_boxes(W)
    any_ok = np.isfinite(tight).all(-1)
    lo, hi = tight[..., :2], tight[..., 2:]
    extent = np.max(hi - lo, axis=-1, keepdims=True)  # (..., 1)
    lo = lo - pad * extent
    hi = hi + pad * extent
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, min_size / 2)
    lo, hi = centre - half, centre + half
    lo = np.clip(lo, 0.0, sizes)
    hi = np.clip(hi, 0.0, sizes)
    box = np.concatenate([lo, hi], axis=-1)
    box[~any_ok] = np.nan
    return box.astype(np.float32)


def _interp_gaps(x: np.ndarray, max_gap: int) -> np.ndarray:
    """Linear interpolation over NaN runs of ``x`` (N,) no longer than ``max_gap`` inside the data."""
    x = x.copy()
    ok = np.isfinite(x)
    if ok.sum() < 2 or max_gap <= 0:
        return x
    idx = np.arange(x.size)
    filled = np.interp(idx, idx[ok], x[ok])
    # run lengths of NaN gaps strictly inside the valid range
    first, last = np.flatnonzero(ok)[[0, -1]]
    i = first
    while i < last:
        if ok[i]:
            i += 1
            continue
        j = i
        while not ok[j]:
            j += 1
        if j - i <= max_gap:
            x[i:j] = filled[i:j]
        i = j
    return x


def smooth_boxes(box: np.ndarray, window: int = 5, max_gap: int | None = None) -> np.ndarray:
    """Smooth boxes (N, ..., 4) along the frame axis with a centred NaN-aware moving average.

    NaN runs of at most ``max_gap`` frames (default ``window``) between known boxes are first
    filled by linear interpolation; longer gaps and the ends stay NaN. ``window`` is the number
    of frames averaged (odd; 1 leaves the boxes as they are apart from gap filling).
    """
    box = np.asarray(box, np.float64)
    if box.ndim < 2 or box.shape[-1] != 4:
        raise ValueError(f"box must be (N, ..., 4), got {box.shape}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    max_gap = window if max_gap is None else int(max_gap)
    n = box.shape[0]
    flat = box.reshape(n, -1)  # (N, K)
    filled = np.stack([_interp_gaps(flat[:, k], max_gap) for k in range(flat.shape[1])], axis=1)
    half = window // 2
    ok = np.isfinite(filled)
    vals = np.where(ok, filled, 0.0)
    cs = np.concatenate([np.zeros((1, vals.shape[1])), np.cumsum(vals, 0)])
    cn = np.concatenate([np.zeros((1, vals.shape[1])), np.cumsum(ok, 0)])
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    s = cs[hi] - cs[lo]
    c = cn[hi] - cn[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(ok, s / np.maximum(c, 1), np.nan)  # unknown stays unknown
    return out.reshape(box.shape).astype(np.float32)
