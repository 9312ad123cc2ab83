"""Pictures for people and TensorBoard: keypoints drawn on frames, residual histograms,
3D skeletons, latent-code scatter plots, and labeled videos.

Figures are built with the object-oriented matplotlib API on the Agg canvas (no pyplot, no
global state, no display needed). Images are RGB ``uint8`` arrays ``(H, W, 3)``; OpenCV
draws on copies, never on the caller's array. Every file is written atomically.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from tqdm import tqdm

from mbw.io.atomic import atomic_path
from mbw.skeleton import Skeleton

__all__ = [
    "draw_keypoints",
    "plot_code_scatter",
    "plot_residual_histograms",
    "plot_skeleton_3d",
    "save_figure",
    "write_labeled_video",
]

ACCEPTED_COLOR = (40, 200, 40)  # RGB green
REJECTED_COLOR = (230, 30, 30)  # RGB red


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


# --------------------------------------------------------------------------- drawing on frames


def draw_keypoints(
    image: np.ndarray,
    W: np.ndarray,
    skeleton: Skeleton | None = None,
    color: tuple[int, int, int] = (255, 200, 0),
    accepted: bool | None = None,
    radius: int | None = None,
    thickness: int | None = None,
) -> np.ndarray:
    """Draw joints (filled circles) and bones (lines) on a copy of ``image``.

    image (H, W, 3) uint8 RGB, W (P, 2) pixels (NaN joints and bones touching them are
    skipped). ``accepted`` True / False draws a green / red outline around the image; None
    draws none. ``radius`` and ``thickness`` default to a size relative to the image.
    Returns the new image (H, W, 3) uint8.
    """
    img = np.ascontiguousarray(np.asarray(image, dtype=np.uint8).copy())
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3), got {img.shape}")
    pts = np.asarray(W, dtype=np.float64).reshape(-1, 2)  # (P, 2)
    h, w = img.shape[:2]
    r = max(2, round(min(h, w) / 100)) if radius is None else int(radius)
    th = max(1, r // 2) if thickness is None else int(thickness)
    ok = np.all(np.isfinite(pts) & (np.abs(pts) < 1e6), axis=-1)  # (P,)
    col = tuple(int(c) for c in color)
    if skeleton is not None:
        for a, b in skeleton.bones:
            if a < len(pts) and b < len(pts) and ok[a] and ok[b]:
                pa = (int(round(pts[a, 0])), int(round(pts[a, 1])))
                pb = (int(round(pts[b, 0])), int(round(pts[b, 1])))
                cv2.line(img, pa, pb, col, th, cv2.LINE_AA)
    dark = tuple(int(c * 0.4) for c in col)
    for p in np.nonzero(ok)[0]:
        c = (int(round(pts[p, 0])), int(round(pts[p, 1])))
        cv2.circle(img, c, r, col, -1, cv2.LINE_AA)
        cv2.circle(img, c, r, dark, 1, cv2.LINE_AA)
    if accepted is not None:
        border = max(2, round(min(h, w) / 80))
        cv2.rectangle(img, (0, 0), (w - 1, h - 1), ACCEPTED_COLOR if accepted else REJECTED_COLOR,
                      2 * border)
    return img


def write_labeled_video(
    frames: Iterable[np.ndarray],
    keypoints: np.ndarray,
    skeleton: Skeleton | None,
    path: str | os.PathLike,
    fps: float = 30,
    accepted: np.ndarray | None = None,
    color: tuple[int, int, int] = (255, 200, 0),
    progress: bool = True,
) -> Path:
    """Write an H.264 ``yuv420p`` mp4 (plays in browsers) of ``frames`` with ``keypoints``
    (N, P, 2) drawn on them, through PyAV (:func:`mbw.io.video.write_video`), with a progress
    bar unless ``progress`` is False.

    frames: N RGB uint8 images (H, W, 3) of one size; ``accepted`` (N,) bool optional
    outline per frame. Written atomically: a reader never sees a partial video. Raises
    ValueError when the frame and keypoint counts or the frame sizes disagree.
    """
    from mbw.io.video import write_video

    path = Path(path)
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[-1] != 2:
        raise ValueError(f"keypoints must be (N, P, 2), got {kp.shape}")
    n = len(kp)
    if n == 0:
        raise ValueError("no frames to write")
    count = 0

    def drawn() -> Iterable[np.ndarray]:
        nonlocal count
        for frame in tqdm(frames, total=n, desc=f"video {path.name}", unit="frame", leave=False,
                          disable=not progress):
            if count >= n:
                raise ValueError(f"more frames than keypoint rows ({n})")
            acc = None if accepted is None else bool(accepted[count])
            yield draw_keypoints(np.asarray(frame, dtype=np.uint8), kp[count], skeleton, color=color, accepted=acc)
            count += 1

    with atomic_path(path) as tmp:
        write_video(tmp, drawn(), fps=float(fps))
        if count != n:
            raise ValueError(f"{count} frames for {n} keypoint rows")
    return path


# --------------------------------------------------------------------------- figures


def plot_residual_histograms(
    residual: np.ndarray,
    threshold: float | None = None,
    view_names: Sequence[str] | None = None,
    bins: int = 40,
) -> Figure:
    """One histogram per view of the per-sample residual (N, V), with the threshold line.

    NaN residuals are left out; each panel's title gives the share at or below threshold.
    """
    res = np.asarray(residual, dtype=np.float64)
    if res.ndim == 1:
        res = res[:, None]
    n_views = res.shape[1]
    names = list(view_names) if view_names is not None else [f"view {v}" for v in range(n_views)]
    if len(names) != n_views:
        raise ValueError(f"{len(names)} view names for {n_views} views")
    fig = _new_figure(3.2 * n_views, 2.8)
    finite = res[np.isfinite(res)]
    hi = float(finite.max()) if finite.size else 1.0
    if threshold is not None and np.isfinite(threshold):
        hi = max(hi, 1.2 * float(threshold))
    edges = np.linspace(0.0, hi if hi > 0 else 1.0, bins + 1).tolist()  # bin edges shared by the views
    for v in range(n_views):
        ax = fig.add_subplot(1, n_views, v + 1)
        r = res[:, v][np.isfinite(res[:, v])]
        ax.hist(r, bins=edges, color="tab:blue", alpha=0.8)
        title = names[v]
        if threshold is not None:
            ax.axvline(threshold, color="tab:red", linestyle="--", label="threshold")
            if r.size:
                title += f"  ({100 * np.mean(r <= threshold):.0f}% <= thr)"
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("residual")
        if v == 0:
            ax.set_ylabel("samples")
    fig.tight_layout()
    return fig


def plot_skeleton_3d(S: np.ndarray, skeleton: Skeleton | None = None, title: str | None = None) -> Figure:
    """3D scatter of one shape S (P, 3) with its bones; equal axis scales, NaN joints skipped."""
    pts = np.asarray(S, dtype=np.float64).reshape(-1, 3)
    ok = np.all(np.isfinite(pts), axis=-1)  # (P,)
    fig = _new_figure(4.0, 4.0)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    if skeleton is not None:
        for a, b in skeleton.bones:
            if a < len(pts) and b < len(pts) and ok[a] and ok[b]:
                ax.plot(*pts[[a, b]].T, color="tab:gray", linewidth=2)
    ax.scatter(*pts[ok].T, color="tab:orange", s=20, depthshade=False)
    if ok.any():
        centre = pts[ok].mean(0)
        half = max(float(np.abs(pts[ok] - centre).max()), 1e-9)
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    if title:
        ax.set_title(title)
    return fig


def plot_code_scatter(code: np.ndarray, residual: np.ndarray, title: str | None = None) -> Figure:
    """Scatter of the first two latent dimensions (N, 2) coloured by residual (N,)."""
    c = np.asarray(code, dtype=np.float64)
    r = np.asarray(residual, dtype=np.float64).reshape(-1)
    if c.ndim != 2 or c.shape[1] < 2 or len(c) != len(r):
        raise ValueError(f"code must be (N, 2) and residual (N,), got {c.shape} and {r.shape}")
    fig = _new_figure(4.5, 3.8)
    ax = fig.add_subplot(1, 1, 1)
    ok = np.isfinite(c[:, :2]).all(-1)
    fin = ok & np.isfinite(r)
    if (ok & ~fin).any():
        ax.scatter(c[ok & ~fin, 0], c[ok & ~fin, 1], s=8, color="lightgray", label="no residual")
    sc = ax.scatter(c[fin, 0], c[fin, 1], c=r[fin], s=8, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="residual")
    ax.set_xlabel("code 0")
    ax.set_ylabel("code 1")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 100) -> Path:
    """Save ``fig`` as a PNG at ``path``, atomically."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi)
    return path
