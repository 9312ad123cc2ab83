"""The detector's crop dataset: one square crop per (frame, view) sample, with its heatmap targets.

The geometry (squared boxes, affine maps, resampling) and the batch type live in
:mod:`mbw.codecs.crops`, the heatmap encoding in :mod:`mbw.codecs.heatmaps`. Training
augmentation (scale, rotation, shift, left/right flip) is folded into the crop's affine map, so
the crop shows real image content at its borders; a flip also permutes the joints with
:meth:`~mbw.skeleton.Skeleton.flip_permutation` (a left paw seen mirrored is a right paw).
Photometric augmentation (colour jitter, blur) is done on the batch by the detector
(:class:`mbw.models.augment.PhotometricAugment`).
"""

from __future__ import annotations

import numpy as np
import torch

from mbw.boxes import tight_boxes
from mbw.codecs.crops import (
    CropBatch,
    CropSample,
    apply_affine,
    augment_matrix,
    crop_matrix,
    invert_affine,
    square_box,
    warp_crop,
)
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.skeleton import Skeleton

__all__ = ["CropBatch", "CropSample", "FrameCache", "KeypointCropDataset"]


class FrameCache:
    """Frames of a sequence decoded once and kept in memory as uint8, up to ``max_bytes``.

    The detector's training crops come from a labeled set of a few hundred samples, drawn
    thousands of times an epoch; with this cache each labeled frame is decoded once (the
    DataModule keeps one per iteration's labeled set) instead of once per crop. Past the budget
    frames are read from ``seq`` as before (its own small LRU cache). The crops are bit for bit
    the same. Pickled (a spawned DataLoader worker) it starts empty.

    Args:
        seq: anything with ``frame(view, index)`` and ``image_size(view)`` (a MultiViewSequence).
        max_bytes: memory budget of the decoded frames.
    """

    def __init__(self, seq, max_bytes: int) -> None:
        self.seq = seq
        self.max_bytes = int(max_bytes)
        self.nbytes = 0
        self._frames: dict[tuple[int, int], np.ndarray] = {}

    def image_size(self, view: int) -> tuple[int, int]:
        return self.seq.image_size(view)

    def frame(self, view: int, index: int) -> np.ndarray:
        """Frame ``index`` of ``view``, (H, W, 3) uint8 RGB (read-only: shared between crops)."""
        key = (int(view), int(index))
        image = self._frames.get(key)
        if image is None:
            image = self.seq.frame(view, index)
            if self.nbytes + image.nbytes <= self.max_bytes:
                image = image.copy()
                image.flags.writeable = False
                self._frames[key] = image
                self.nbytes += image.nbytes
        return image

    def __len__(self) -> int:
        return len(self._frames)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_frames": {}, "nbytes": 0}


class KeypointCropDataset(torch.utils.data.Dataset):
    """Square crops of (frame, view) samples with Gaussian heatmap targets.

    Args:
        seq: the frames (anything with ``frame(view, index) -> (H, W, 3) uint8 RGB`` and
            ``image_size(view) -> (width, height)``, e.g. a MultiViewSequence).
        samples: (M, 2) int (frame, view).
        W: (N, V, P, 2) targets in full-image pixels, NaN where missing; None for inference.
        box: (N, V, 4) x0, y0, x1, y1. A NaN box falls back to the targets' tight box, then
            to the whole image (without margin).
        codec: the crop and heatmap sizes and the targets' sigma (the detector's codec).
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
        codec: HeatmapCodec,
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
        self.codec = codec
        self.augment = bool(augment)
        self.margin = float(margin)
        self.seed = int(seed)
        if skeleton is not None and len(skeleton.pairs) > 0:
            self.flip_prob = 0.5
            self.flip_perm = np.asarray(skeleton.flip_permutation())
        else:
            self.flip_prob = 0.0
            self.flip_perm = np.arange(self.num_joints)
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
            b = tight_boxes(self.W[frame, view])
            if np.isfinite(b).all():
                return b.astype(np.float64), self.margin
        w, h = self.seq.image_size(view)
        return np.array([-0.5, -0.5, w - 0.5, h - 0.5]), 0.0

    def sample_matrix(self, frame: int, view: int) -> np.ndarray:
        """(3, 3) image -> crop for a sample without augmentation."""
        box, margin = self.crop_box(frame, view)
        centre, side = square_box(box, margin)
        return crop_matrix(centre, float(side), self.codec.input_size)

    def _rng(self, index: int) -> np.random.Generator:
        info = torch.utils.data.get_worker_info()
        key = [self.seed, index, int(self._draws[index])] + ([info.seed % 2**32] if info is not None else [])
        self._draws[index] += 1
        return np.random.default_rng(key)

    def __getitem__(self, index: int) -> CropSample:
        frame, view = (int(x) for x in self.samples[index])
        M = self.sample_matrix(frame, view)  # (3, 3) image -> crop
        perm = np.arange(self.num_joints)
        if self.augment:
            aug, flipped = augment_matrix(self._rng(index), self.codec.input_size, flip_prob=self.flip_prob)
            M = aug @ M
            if flipped:
                perm = self.flip_perm
        A = M[:2]
        image = warp_crop(self.seq.frame(view, frame), A, self.codec.input_size)  # (S, S, 3) uint8
        P = self.num_joints
        if self.W is not None:
            kp = apply_affine(A, self.W[frame, view])[perm]  # (P, 2) crop px
            keypoints = torch.from_numpy(kp).float()
            heatmap, weight = self.codec.encode(keypoints)  # (P, h, h), (P,): 0 outside the heatmap
        else:
            heatmap = self.codec.blank(P)
            weight = torch.zeros(P)
            keypoints = torch.full((P, 2), float("nan"))
        return CropSample(
            image=torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0),
            heatmap=heatmap,
            weight=weight,
            keypoints=keypoints,
            affine=torch.from_numpy(invert_affine(A)).float(),
            frame=frame,
            view=view,
            augmented=self.augment,
        )
