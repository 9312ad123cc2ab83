"""Which frames to label first: k-means on downsampled frames of all views (as DeepLabCut's
frame extraction does), with time as one more feature so the picks also spread through the
video. One frame per cluster: the one nearest the cluster's centre."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

#: Width and height frames are shrunk to before clustering.
THUMB_SIZE: tuple[int, int] = (32, 24)


def default_count(num_frames: int, fraction: float = 0.015, least: int = 3) -> int:
    """Frames to suggest: ``fraction`` of the video, but at least ``least`` (the shape prior
    needs 3 labeled frames) and at most all of them."""
    return int(min(num_frames, max(least, round(fraction * num_frames))))


def candidate_frames(num_frames: int, max_candidates: int = 1000) -> np.ndarray:
    """At most ``max_candidates`` frame indices spread evenly over the video (M,) int64."""
    m = min(num_frames, max_candidates)
    return np.unique(np.linspace(0, num_frames - 1, m).round().astype(np.int64))


def thumbnail(image: np.ndarray, size: tuple[int, int] = THUMB_SIZE) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (h * w,) float32 grey levels in [0, 1] of a ``size`` thumbnail."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, size, interpolation=cv2.INTER_AREA).astype(np.float32).ravel() / 255.0


def frame_features(
    seq, frames: np.ndarray, progress: Callable[[int, int], None] | None = None
) -> np.ndarray:
    """(M, V * h * w) appearance features: the thumbnails of every view of each frame."""
    feats = []
    for n, i in enumerate(frames):
        feats.append(np.concatenate([thumbnail(seq.frame(v, int(i))) for v in range(seq.num_views)]))
        if progress is not None:
            progress(n + 1, len(frames))
    return np.stack(feats)


def kmeans_pick(
    features: np.ndarray, frames: np.ndarray, k: int, time_weight: float = 1.0, seed: int = 0
) -> list[int]:
    """``k`` frames out of ``frames`` (M,), one per k-means cluster of ``features`` (M, D).

    Appearance is centred; the frame's position in time is appended, scaled so that
    ``time_weight=1`` gives it the spread of the appearance features. Sorted frame indices.
    """
    frames = np.asarray(frames, np.int64)
    m = len(frames)
    if k >= m:
        return sorted(frames.tolist())
    X = np.asarray(features, np.float32)
    X = X - X.mean(0)
    spread = float(np.sqrt((X**2).sum(1).mean())) or 1.0
    t = (frames - frames.min()) / max(1, frames.max() - frames.min()) - 0.5  # (M,) in [-0.5, 0.5]
    X = np.concatenate([X, (time_weight * spread * 2.0 * t)[:, None].astype(np.float32)], 1)
    cv2.setRNGSeed(int(seed))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    _, assign, centres = cv2.kmeans(X, int(k), None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    assign = assign.ravel()
    picks = []
    for c in range(int(k)):
        members = np.flatnonzero(assign == c)
        if members.size == 0:
            continue
        d = ((X[members] - centres[c]) ** 2).sum(1)
        picks.append(int(frames[members[int(np.argmin(d))]]))
    return sorted(set(picks))


def suggest_frames(
    seq,
    fraction: float = 0.015,
    count: int | None = None,
    max_candidates: int = 1000,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> list[int]:
    """Frames of ``seq`` (a :class:`~mbw.sequence.MultiViewSequence`) to label first: ``count``
    (default :func:`default_count`) frames spread in time and appearance across all views."""
    k = default_count(seq.num_frames, fraction) if count is None else int(count)
    frames = candidate_frames(seq.num_frames, max_candidates)
    feats = frame_features(seq, frames, progress)
    return kmeans_pick(feats, frames, k, seed=seed)
