"""Boxes per (frame, view) from 2D keypoints, and their temporal smoothing: the one home of boxes.

A box is ``x0, y0, x1, y1`` in full-image pixels, NaN where unknown. Padding is always the same
thing: ``pad`` times the keypoints' larger extent (width or height of their tight box), added on
every side; a padded box is never smaller than ``min_size`` pixels per side (a single joint still
gives a box) and is clipped to the image.

* :func:`tight_boxes`: the extent of the present joints, unpadded and unclipped (``mbw lift``'s
  MBW-Zoo ``bbox``, COCO boxes, the crops of a labeled sample).
* :func:`box_diagonal`: the normaliser of every error in box-diagonal units (numpy and torch).
* :func:`boxes_from_keypoints`: padded and clipped, per sample.
* :func:`smooth_boxes`: a moving average over frames.
* :func:`sequence_boxes`: padded, smoothed and, with ``grow``, completed over time: every sample
  of a sequence gets a box (``mbw track`` without completion; the loop with it).
* :func:`label_boxes`: the loop's boxes, from a labeled set and the iteration's candidates, with
  :class:`BoxConfig`'s padding (the MBW appendix pads the candidate boxes so that a detector
  crop keeps the whole animal; boxes around denoised detections are padded less).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

#: default padding of :func:`boxes_from_keypoints` and ``mbw track``, a fraction of the larger side, per side
CANDIDATE_PAD = 0.1


@dataclass
class BoxConfig:
    """The loop's boxes per sample (:func:`label_boxes`).

    Args:
        pad: padding around flow candidates and manual labels (iteration 0): this fraction of the
            keypoints' larger extent, added on every side.
        pad_detections: the same padding around denoised detections (later iterations).
        smooth: temporal smoothing window, frames (1: none).
    """

    pad: float = 0.25
    pad_detections: float = 0.1
    smooth: int = 5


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


def sequence_boxes(W: np.ndarray, image_sizes: Sequence[tuple[int, int]] | np.ndarray, pad: float, window: int,
                   grow: float | None = 1.3) -> np.ndarray:
    """(N, V, 4) float32 boxes of every sample of a sequence from keypoints ``W`` (N, V, P, 2).

    Each box is :func:`boxes_from_keypoints` of the sample (``pad`` times the keypoints' larger
    extent on every side, at least 8 pixels per side, clipped to ``image_sizes[v]``, (width,
    height) per view), then :func:`smooth_boxes` over ``window`` frames (``window`` 1: none).

    ``grow`` None leaves the samples without keypoints (beyond the smoothing's gap filling) NaN.
    Otherwise they get a box interpolated in time between the nearest known boxes of their view
    (held constant beyond the first and last), enlarged by ``grow`` about its centre since the
    animal may have moved, clipped to the image; a view with no keypoints at all gets the whole
    image.
    """
    n, v = W.shape[:2]
    box = np.full((n, v, 4), np.nan, np.float32)
    idx = np.arange(n)
    for k in range(v):
        w, h = image_sizes[k]
        b = boxes_from_keypoints(W[:, k], image_sizes[k], pad=pad)
        if window > 1:
            b = smooth_boxes(b, window=window)
        known = np.isfinite(b).all(-1)
        if grow is not None and not known.any():
            b[:] = (0, 0, w, h)
        elif grow is not None and not known.all():
            for c in range(4):
                b[~known, c] = np.interp(idx[~known], idx[known], b[known, c])
            centre = 0.5 * (b[~known, :2] + b[~known, 2:])
            half = 0.5 * grow * (b[~known, 2:] - b[~known, :2])
            b[~known] = np.concatenate([centre - half, centre + half], -1)
            b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0, w)
            b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0, h)
        box[:, k] = b
    return box


def label_boxes(W: np.ndarray, accepted: np.ndarray, candidates: np.ndarray,
                image_sizes: Sequence[tuple[int, int]] | np.ndarray, config: BoxConfig,
                detections: bool) -> np.ndarray:
    """The loop's (N, V, 4) boxes: :func:`sequence_boxes` (completed over time) around the labels
    ``W`` (N, V, P, 2) where ``accepted`` (N, V), else around the iteration's (rejected)
    ``candidates``, which are mostly in the right place even when a joint or two is off. Padded
    by ``config.pad_detections`` when the candidates are ``detections``, else by ``config.pad``."""
    pad = config.pad_detections if detections else config.pad
    return sequence_boxes(np.where(accepted[..., None, None], W, candidates), image_sizes, pad=pad,
                          window=config.smooth)
