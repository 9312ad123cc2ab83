"""Crop geometry shared by the detector and its datasets: boxes to squares, affine maps both ways,
the resampling, and the typed crops and batches that pass between them.

A sample's box (x0, y0, x1, y1, full-image pixels) is squared and widened by a margin, then
mapped onto an ``input_size`` square crop by an affine map ``A`` (image -> crop). Training
augmentation (scale, rotation, shift, left/right flip) is a second affine map in crop
coordinates that is *folded into* ``A`` before the one resampling (:func:`augment_matrix`), so
keypoints move with exactly the matrix the pixels move with. All coordinates use pixel centres
at integers (OpenCV's convention). Models and datamodules both import this module; neither
imports the other (as in mmpose's ``codecs``).
"""

from __future__ import annotations

import math
from typing import NotRequired, TypedDict

import cv2
import numpy as np
from torch import Tensor

#: the smallest square side (image pixels) a crop may have
MIN_SIDE = 16.0


class CropSample(TypedDict):
    """One crop, as a dataset returns it."""

    image: Tensor  # (3, S, S) float in [0, 1]
    heatmap: Tensor  # (P, h, h) float; zeros for inference
    weight: Tensor  # (P,) float: 1 where the joint is a target inside the crop, else 0
    keypoints: Tensor  # (P, 2) crop pixels; NaN where missing
    affine: Tensor  # (2, 3) crop -> image
    frame: int
    view: int
    augmented: bool  # photometric augmentation applies to this crop


class CropBatch(TypedDict):
    """B crops after collation: each :class:`CropSample` field gains a leading B axis."""

    image: Tensor  # (B, 3, S, S)
    heatmap: Tensor  # (B, P, h, h)
    weight: Tensor  # (B, P)
    keypoints: Tensor  # (B, P, 2)
    affine: Tensor  # (B, 2, 3)
    frame: Tensor  # (B,) int64
    view: Tensor  # (B,) int64
    augmented: NotRequired[Tensor]  # (B,) bool; absent: no photometric augmentation


def square_box(box: np.ndarray, margin: float = 0.15, min_side: float = MIN_SIDE) -> tuple[np.ndarray, np.ndarray]:
    """(..., 4) boxes -> centres (..., 2) and square sides (...,): the longer edge plus ``margin``
    of it on each side, at least ``min_side``."""
    box = np.asarray(box, np.float64)
    centre = 0.5 * (box[..., :2] + box[..., 2:])
    edge = np.maximum(box[..., 2] - box[..., 0], box[..., 3] - box[..., 1])
    side = np.maximum(edge * (1.0 + 2.0 * margin), min_side)
    return centre, side


def crop_matrix(centre: np.ndarray, side: float, size: int) -> np.ndarray:
    """(3, 3) image -> crop: the square of ``side`` around ``centre`` onto ``size`` pixels."""
    k = size / float(side)
    c = (size - 1) / 2.0
    return np.array([[k, 0.0, c - k * centre[0]], [0.0, k, c - k * centre[1]], [0.0, 0.0, 1.0]])


def augment_matrix(
    rng: np.random.Generator,
    size: int,
    scale: tuple[float, float] = (0.75, 1.25),
    rotation: float = 30.0,
    shift: float = 0.08,
    flip_prob: float = 0.5,
) -> tuple[np.ndarray, bool]:
    """A random (3, 3) crop -> crop map about the crop centre, and whether it mirrors."""
    c = (size - 1) / 2.0
    s = rng.uniform(*scale)
    a = math.radians(rng.uniform(-rotation, rotation))
    t = rng.uniform(-shift, shift, 2) * size
    flip = bool(rng.random() < flip_prob)
    to_origin = np.array([[1.0, 0, -c], [0, 1.0, -c], [0, 0, 1.0]])
    mirror = np.diag([-1.0 if flip else 1.0, 1.0, 1.0])
    rot_scale = np.array([[s * math.cos(a), -s * math.sin(a), 0], [s * math.sin(a), s * math.cos(a), 0], [0, 0, 1.0]])
    back = np.array([[1.0, 0, c + t[0]], [0, 1.0, c + t[1]], [0, 0, 1.0]])
    return back @ rot_scale @ mirror @ to_origin, flip


def invert_affine(A: np.ndarray) -> np.ndarray:
    """(..., 2, 3) affine maps -> their inverses (..., 2, 3)."""
    A = np.asarray(A, np.float64)
    L, t = A[..., :2], A[..., 2:]
    Li = np.linalg.inv(L)
    return np.concatenate([Li, -Li @ t], -1)


def apply_affine(A: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (..., P, 2) points by (..., 2, 3) affine maps (NaN stays NaN)."""
    A = np.asarray(A, np.float64)
    points = np.asarray(points, np.float64)
    return points @ np.swapaxes(A[..., :2], -1, -2) + A[..., None, :, 2]


def warp_crop(image: np.ndarray, A: np.ndarray, size: int) -> np.ndarray:
    """Resample ``image`` (H, W, 3) uint8 through the (2, 3) image -> crop map ``A``.

    Shrinking by more than 2x first area-averages the image by an integer factor, so small
    crops of large frames do not alias.
    """
    A = np.asarray(A, np.float64)
    k = math.sqrt(abs(np.linalg.det(A[:, :2])))
    f = int(1.0 / k) if k > 0 else 1
    if f >= 2:
        h, w = image.shape[:2]
        hs, ws = max(1, h // f), max(1, w // f)
        image = cv2.resize(image, (ws, hs), interpolation=cv2.INTER_AREA)
        # small-image pixel x_s = (x + 0.5) * ws / w - 0.5, so x = (x_s + 0.5) * w / ws - 0.5
        up = np.array([[w / ws, 0, 0.5 * w / ws - 0.5], [0, h / hs, 0.5 * h / hs - 0.5], [0, 0, 1.0]])
        A = A @ up
    return cv2.warpAffine(
        image, A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0)
    )
