"""Detector crops: box geometry, affine maps both ways, the crop dataset and its augmentation.

A sample's box (x0, y0, x1, y1, full-image pixels) is squared and widened by a margin, then
mapped onto an ``input_size`` square crop by an affine map ``A`` (image -> crop). Training
augmentation (scale, rotation, shift, left/right flip) is a second affine map in crop
coordinates that is *folded into* ``A`` before the one resampling, so the crop shows real image
content at its borders and keypoints move with exactly the matrix the pixels move with. A flip
also permutes the joints with :meth:`~mbw.skeleton.Skeleton.flip_permutation` (a left paw seen
mirrored is a right paw). Photometric augmentation (colour jitter, blur) is done on the batch by
:class:`PhotometricAugment` (kornia), which the detector applies to augmented samples.

All coordinates use pixel centres at integers (OpenCV's convention).
"""

from __future__ import annotations

import math
from typing import TypedDict

import cv2
import kornia.augmentation as KA
import numpy as np
import torch
from torch import Tensor, nn

from mbw.models.heatmaps import crop_to_heatmap, gaussian_heatmaps
from mbw.skeleton import Skeleton

#: the smallest square side (image pixels) a crop may have
MIN_SIDE = 16.0


class CropBatch(TypedDict):
    """One crop (a batch of them after collation adds a leading B axis)."""

    image: Tensor  # (3, S, S) float in [0, 1]
    heatmap: Tensor  # (P, h, h) float; zeros for inference
    weight: Tensor  # (P,) float: 1 where the joint is a target inside the crop, else 0
    keypoints: Tensor  # (P, 2) crop pixels; NaN where missing
    affine: Tensor  # (2, 3) crop -> image
    frame: int
    view: int
    augmented: bool  # photometric augmentation applies to this crop


# -- geometry ------------------------------------------------------------------------------------
def boxes_from_keypoints(W: np.ndarray) -> np.ndarray:
    """(..., P, 2) keypoints -> (..., 4) tight boxes x0, y0, x1, y1; NaN where no joint is finite."""
    W = np.asarray(W, np.float64)
    finite = np.isfinite(W).all(-1, keepdims=True)  # (..., P, 1)
    any_ = finite.any(-2)[..., 0]
    with np.errstate(invalid="ignore"):
        lo = np.where(finite, W, np.inf).min(-2)
        hi = np.where(finite, W, -np.inf).max(-2)
    box = np.concatenate([lo, hi], -1)
    box[~any_] = np.nan
    return box.astype(np.float32)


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


# -- dataset -----------------------------------------------------------------------------------
class KeypointCropDataset(torch.utils.data.Dataset):
    """Square crops of (frame, view) samples with Gaussian heatmap targets.

    Args:
        seq: the frames (anything with ``frame(view, index) -> (H, W, 3) uint8 RGB`` and
            ``image_size(view) -> (width, height)``, e.g. a MultiViewSequence).
        samples: (M, 2) int (frame, view).
        W: (N, V, P, 2) targets in full-image pixels, NaN where missing; None for inference.
        box: (N, V, 4) x0, y0, x1, y1. A NaN box falls back to the targets' tight box, then
            to the whole image (without margin).
        input_size: crop side in pixels.
        heatmap_size: heatmap side in pixels.
        sigma: Gaussian sigma in heatmap pixels.
        augment: random scale, rotation, shift and (with a skeleton that has left/right pairs)
            flip; items are marked for photometric augmentation.
        skeleton: gives the joint permutation of a flip; without pairs no flip is done.
        margin: box margin on each side, as a fraction of the longer box edge.
        seed: augmentation seed.
        num_joints: P when ``W`` is None (inference); default from ``W``.
    """

    def __init__(
        self,
        seq,
        samples: np.ndarray,
        W: np.ndarray | None,
        box: np.ndarray,
        input_size: int = 256,
        heatmap_size: int = 64,
        sigma: float = 2.0,
        augment: bool = False,
        skeleton: Skeleton | None = None,
        margin: float = 0.15,
        seed: int = 0,
        num_joints: int | None = None,
    ) -> None:
        self.seq = seq
        self.samples = np.asarray(samples, np.int64).reshape(-1, 2)
        self.W = None if W is None else np.asarray(W, np.float32)
        self.box = np.asarray(box, np.float32)
        if self.W is not None:
            num_joints = self.W.shape[2]
        if num_joints is None:
            num_joints = skeleton.num_joints if skeleton is not None else None
        if num_joints is None:
            raise ValueError("num_joints is needed when W is None and no skeleton is given")
        self.num_joints = int(num_joints)
        self.input_size = int(input_size)
        self.heatmap_size = int(heatmap_size)
        self.sigma = float(sigma)
        self.augment = bool(augment)
        self.margin = float(margin)
        self.seed = int(seed)
        can_flip = skeleton is not None and len(skeleton.pairs) > 0
        self.flip_prob = 0.5 if can_flip else 0.0
        self.flip_perm = np.asarray(skeleton.flip_permutation() if can_flip else range(self.num_joints))
        self._draws = np.zeros(len(self.samples), np.int64)

    def __len__(self) -> int:
        return len(self.samples)

    def crop_box(self, frame: int, view: int) -> tuple[np.ndarray, float]:
        """(4,) the box used for a sample and its margin, after the NaN fallbacks (the
        targets' tight box, then the whole image without margin)."""
        b = self.box[frame, view]
        if np.isfinite(b).all() and b[2] >= b[0] and b[3] >= b[1]:
            return b.astype(np.float64), self.margin
        if self.W is not None:
            b = boxes_from_keypoints(self.W[frame, view])
            if np.isfinite(b).all():
                return b.astype(np.float64), self.margin
        w, h = self.seq.image_size(view)
        return np.array([-0.5, -0.5, w - 0.5, h - 0.5]), 0.0

    def sample_matrix(self, frame: int, view: int) -> np.ndarray:
        """(3, 3) image -> crop for a sample without augmentation."""
        box, margin = self.crop_box(frame, view)
        centre, side = square_box(box, margin)
        return crop_matrix(centre, float(side), self.input_size)

    def _rng(self, index: int) -> np.random.Generator:
        info = torch.utils.data.get_worker_info()
        key = [self.seed, index, int(self._draws[index])] + ([info.seed % 2**32] if info is not None else [])
        self._draws[index] += 1
        return np.random.default_rng(key)

    def __getitem__(self, index: int) -> CropBatch:
        frame, view = (int(x) for x in self.samples[index])
        M = self.sample_matrix(frame, view)  # (3, 3) image -> crop
        perm = np.arange(self.num_joints)
        if self.augment:
            aug, flipped = augment_matrix(self._rng(index), self.input_size, flip_prob=self.flip_prob)
            M = aug @ M
            if flipped:
                perm = self.flip_perm
        A = M[:2]
        image = warp_crop(self.seq.frame(view, frame), A, self.input_size)  # (S, S, 3) uint8
        P, h = self.num_joints, self.heatmap_size
        if self.W is not None:
            kp = apply_affine(A, self.W[frame, view])[perm]  # (P, 2) crop px
            hm_xy = crop_to_heatmap(torch.from_numpy(kp).float(), self.input_size, h)  # (P, 2)
            inside = torch.isfinite(hm_xy).all(-1) & (hm_xy >= -0.5).all(-1) & (hm_xy < h - 0.5).all(-1)
            hm_xy = torch.where(inside[:, None], hm_xy, torch.full_like(hm_xy, float("nan")))
            heatmap = gaussian_heatmaps(hm_xy, (h, h), self.sigma)  # (P, h, h)
            weight = inside.float()
            keypoints = torch.from_numpy(kp).float()
        else:
            heatmap = torch.zeros(P, h, h)
            weight = torch.zeros(P)
            keypoints = torch.full((P, 2), float("nan"))
        return CropBatch(
            image=torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0),
            heatmap=heatmap,
            weight=weight,
            keypoints=keypoints,
            affine=torch.from_numpy(invert_affine(A)).float(),
            frame=frame,
            view=view,
            augmented=self.augment,
        )


class PhotometricAugment(nn.Module):
    """Colour jitter and Gaussian blur (kornia) on a batch (B, 3, S, S) in [0, 1]; geometry untouched."""

    def __init__(self, jitter: float = 0.3, hue: float = 0.03, blur_prob: float = 0.3) -> None:
        super().__init__()
        self.ops = nn.Sequential(
            KA.ColorJiggle(jitter, jitter, jitter, hue, p=0.8),
            KA.RandomGaussianBlur((5, 5), (0.1, 1.5), p=blur_prob),
        )

    def forward(self, images: Tensor) -> Tensor:
        return self.ops(images).clamp(0.0, 1.0)
