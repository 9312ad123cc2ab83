"""The base DataModule: one multi-view sequence, its manual labels and the growing labeled set.

A new category plugs in by subclassing :class:`MultiViewKeypointDataModule` and overriding the
three ``load_*`` hooks (where frames come from, where manual labels come from, the skeleton);
ground truth for evaluation is an optional fourth hook. Everything else -- validation of the
input, the held-out split, crops for the detector, the labeled set that the bootstrap callback
rebuilds after each iteration -- lives here.
"""

from __future__ import annotations

import functools
import zlib
from typing import TYPE_CHECKING

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_info
from torch.utils.data import DataLoader, RandomSampler, Sampler, WeightedRandomSampler

from mbw.codecs.heatmaps import HeatmapCodec
from mbw.errors import ConfigError
from mbw.io.ground_truth import GroundTruth
from mbw.labels import LabelSet
from mbw.sequence import MultiViewSequence
from mbw.skeleton import Skeleton

if TYPE_CHECKING:  # imported where used: the crops module loads on the first loader
    from mbw.datamodules.crops import FrameCache


class MultiViewKeypointDataModule(L.LightningDataModule):
    """Frames of V synchronized views, manual labels on a few frames, and the labeled set.

    Subclasses override :meth:`load_sequence`, :meth:`load_manual_labels` and
    :meth:`load_skeleton` (and optionally :meth:`load_ground_truth`).

    Args:
        codec: the detector's heatmap codec (crop size, heatmap size, sigma), which the
            detector's crops and their targets are made with. ``mbw fit`` links it from the
            detector (``model.init_args.codec``, its one place in a config); a script passes the
            detector's ``codec``. None: not given yet (the detector's loaders need it).
        margin: crop margin around each box, as a fraction of the box size.
        batch_size: detector minibatch size.
        num_workers: DataLoader workers.
        val_fraction: fraction of labeled frames held out for detector model selection
            (chosen by a hash of the frame index, so a frame stays in its split across iterations).
        augment: augment detector training crops.
        samples_per_epoch: detector training crops per epoch, drawn with replacement from the
            labeled set (None: one pass over it). With 1-2% of frames labeled the labeled set can be
            a dozen crops, so a fixed budget keeps an epoch a useful number of optimizer steps.
        seed: seed for augmentation and sampling.
        frame_cache_mb: memory for the labeled set's decoded frames (uint8), so the detector's
            crops decode each labeled frame once per iteration, not once per crop (the crops are
            the same); 0 turns it off. Past the budget frames are read as before.
        manual_share: the expected share of each epoch's crops drawn from the manual labels (with
            ``samples_per_epoch``); 0 draws every labeled sample alike, so a handful of manual
            frames among hundreds of pseudo-labels are a few percent of the crops. The default 0.2
            raised the final PCK AUC on 6 of 6 synthetic runs (+0.004 to +0.011, docs/benchmarks.md,
            "The manual labels' share of the crops").
    """

    def __init__(
        self,
        codec: HeatmapCodec | None = None,
        margin: float = 0.15,
        batch_size: int = 16,
        num_workers: int = 0,
        val_fraction: float = 0.15,
        augment: bool = True,
        samples_per_epoch: int | None = None,
        seed: int = 0,
        frame_cache_mb: float = 512,
        manual_share: float = 0.2,
    ) -> None:
        super().__init__()
        self.codec = codec
        self.margin = margin
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.val_fraction = val_fraction
        self.augment = augment
        self.samples_per_epoch = samples_per_epoch
        self.seed = seed
        self.frame_cache_mb = frame_cache_mb
        if not 0.0 <= manual_share < 1.0:
            raise ConfigError(f"data: manual_share must be in [0, 1), got {manual_share!r}")
        self.manual_share = float(manual_share)
        self._frame_cache: FrameCache | None = None  # a FrameCache of the current labeled set, made on first use
        self._epoch_draws = 0
        self.sequence: MultiViewSequence | None = None
        self.W_manual: np.ndarray | None = None
        self.manual: np.ndarray | None = None
        self.ground_truth: GroundTruth | None = None
        self.labels: LabelSet | None = None

    # -- hooks a category overrides ------------------------------------------------------
    def load_sequence(self) -> MultiViewSequence:
        """The frames: a :class:`~mbw.sequence.MultiViewSequence` (read lazily)."""
        raise TypeError(f"{type(self).__name__} must override load_sequence()")

    def load_manual_labels(self) -> tuple[np.ndarray, np.ndarray]:
        """Manual labels: ``W`` (N, V, P, 2) pixels with NaN where unlabeled, ``manual`` (N, V)."""
        raise TypeError(f"{type(self).__name__} must override load_manual_labels()")

    def load_skeleton(self) -> Skeleton:
        """The category's skeleton (joint names, bones, left/right pairs)."""
        raise TypeError(f"{type(self).__name__} must override load_skeleton()")

    def load_ground_truth(self) -> GroundTruth | None:
        """Ground truth for evaluation, when the data has it (synthetic scenes do)."""
        return None

    def label_source(self) -> str:
        """A name for the manual labels in error messages (a file or folder)."""
        return type(self).__name__

    # -- linked into the detector's arguments by the CLI ------------------------------------
    @functools.cached_property
    def skeleton(self) -> Skeleton:
        """:meth:`load_skeleton`'s skeleton; without left/right pairs, pairs inferred from the joint
        names (``left_ear``/``right_ear``, ``l_paw``/``r_paw``, ``LeftHand``/``RightHand``), said in
        the log. The pairs drive flip augmentation and the flip test."""
        skeleton, inferred = self.load_skeleton().with_inferred_pairs()
        if inferred:
            rank_zero_info(f"mbw: the skeleton has no left/right pairs; inferred from the joint names: "
                           f"{skeleton.describe_pairs()}")
        return skeleton

    @property
    def num_joints(self) -> int:
        return self.skeleton.num_joints

    @property
    def flip_pairs(self) -> list[tuple[int, int]]:
        return list(self.skeleton.pairs)

    @property
    def joint_names(self) -> list[str]:
        return list(self.skeleton.names)

    @property
    def bones(self) -> list[tuple[int, int]]:
        return list(self.skeleton.bones)

    # -- Lightning ---------------------------------------------------------------------------
    def setup(self, stage: str | None = None) -> None:
        if self.sequence is not None:
            return
        self.sequence = self.load_sequence()
        W, manual = self.load_manual_labels()
        self.W_manual = np.asarray(W, np.float32)
        self.manual = np.asarray(manual, bool)
        self.validate()
        self.ground_truth = self.load_ground_truth()
        if self.labels is None:
            self.labels = LabelSet(W=self.W_manual.copy(), manual=self.manual)

    def validate(self) -> None:
        """Check the manual labels against the frames and the skeleton, before any training."""
        from mbw.sequence import validate_labels

        assert self.sequence is not None and self.W_manual is not None and self.manual is not None, \
            "call setup() first"
        validate_labels(self.sequence, self.W_manual, self.manual, self.label_source(),
                        skeleton=self.skeleton)
        n = self.sequence.num_frames
        if len(self.W_manual) != n:  # label file longer (unlabeled tail) or shorter than the video
            pad = max(0, n - len(self.W_manual))
            self.W_manual = np.concatenate(
                [self.W_manual[:n], np.full((pad, *self.W_manual.shape[1:]), np.nan, np.float32)])
            self.manual = np.concatenate([self.manual[:n], np.zeros((pad, self.manual.shape[1]), bool)])

    def set_labels(self, labels: LabelSet) -> None:
        """Replace the labeled set (the bootstrap callback calls this after each iteration)."""
        self.labels = labels
        self._frame_cache = None  # the next iteration's frames

    # -- splits and loaders ----------------------------------------------------------------------
    def is_val_frame(self, frames: np.ndarray) -> np.ndarray:
        """(M,) bool: the frame is in the held-out split (stable hash of the frame index)."""
        h = np.array([zlib.crc32(f"{self.seed}:{int(f)}".encode()) for f in np.ravel(frames)], np.int64)
        return (h % 10_000) < self.val_fraction * 10_000

    def labeled_samples(self, split: str) -> np.ndarray:
        """(M, 2) int (frame, view) of accepted samples in ``split`` ("train", "val" or "all")."""
        assert self.labels is not None, "call setup() first"
        n, v = np.nonzero(self.labels.accepted)
        samples = np.stack([n, v], 1).astype(np.int64)
        if split == "all" or len(samples) == 0:
            return samples
        val = self.is_val_frame(samples[:, 0])
        if val.all() or not val.any():  # too few frames to split: keep one frame for validation
            val = samples[:, 0] == samples[0, 0]
        return samples[val] if split == "val" else samples[~val]

    def crop_dataset(self, samples: np.ndarray, augment: bool, with_targets: bool = True):
        from mbw.datamodules.crops import KeypointCropDataset

        # augmentation keyed by the epoch: a run resumed from a checkpoint draws the same crops
        epoch = self.trainer.current_epoch if self.trainer is not None else 0
        assert self.sequence is not None and self.labels is not None, "call setup() first"
        if self.codec is None:
            raise ValueError(f"{type(self).__name__} has no codec: give it the detector's (codec=model.codec)")
        frames: MultiViewSequence | FrameCache = self.sequence
        if self.frame_cache_mb > 0:
            from mbw.datamodules.crops import FrameCache

            if self._frame_cache is None or self._frame_cache.seq is not self.sequence:
                self._frame_cache = FrameCache(self.sequence, int(self.frame_cache_mb * 2**20))
            frames = self._frame_cache
        return KeypointCropDataset(
            frames, samples, self.labels.training_W() if with_targets else None, self.labels.box,
            codec=self.codec, augment=augment, skeleton=self.skeleton, margin=self.margin,
            seed=self.seed * 100_003 + int(epoch),
        )

    def _loader(self, samples: np.ndarray, augment: bool, shuffle: bool) -> DataLoader:
        return DataLoader(
            self.crop_dataset(samples, augment), batch_size=self.batch_size, shuffle=shuffle,
            num_workers=self.num_workers, persistent_workers=False, drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        samples = self.labeled_samples("train")
        if not self.samples_per_epoch:
            return self._loader(samples, self.augment, shuffle=True)
        # a new draw each time the loader is rebuilt, keyed by the epoch so a resumed run draws the same
        epoch = self.trainer.current_epoch if self.trainer is not None else self._epoch_draws
        self._epoch_draws += 1
        gen = torch.Generator().manual_seed(self.seed * 100_003 + int(epoch))
        weights = self.sample_weights(samples)
        sampler: Sampler[int]
        if weights is None:
            sampler = RandomSampler(range(len(samples)), replacement=True, num_samples=self.samples_per_epoch,
                                    generator=gen)
        else:
            sampler = WeightedRandomSampler(weights, self.samples_per_epoch, replacement=True, generator=gen)
        return DataLoader(self.crop_dataset(samples, self.augment), batch_size=self.batch_size,
                          sampler=sampler, num_workers=self.num_workers, drop_last=False)

    def sample_weights(self, samples: np.ndarray) -> list[float] | None:
        """(M,) draw weights of the training ``samples`` that give the manual ones
        ``manual_share`` of the crops; None to draw them alike (no share, or all or none manual)."""
        assert self.labels is not None, "call setup() first"
        is_manual = self.labels.manual[samples[:, 0], samples[:, 1]] if len(samples) else np.zeros(0, bool)
        m = int(is_manual.sum())
        if self.manual_share <= 0 or m == 0 or m == len(samples):
            return None
        w = np.where(is_manual, self.manual_share / m, (1.0 - self.manual_share) / (len(samples) - m))
        return w.tolist()

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.labeled_samples("val"), False, shuffle=False)
