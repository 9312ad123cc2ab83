"""A DataModule for a folder in the MBW-Zoo layout.

::

    ROOT/images/CAM_<k>/0000.jpg ...   (or ROOT/images/CAM_<k>.mp4)
    ROOT/annot/CAM_<k>.pkl             one dict per frame; manual labels in ``W_GT``
    ROOT/skeleton.json                 optional: names, bones, pairs
    ROOT/ground_truth.npz              optional: ``W`` (N,V,P,2), ``S``, ``visible`` (evaluation only)
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mbw.datamodules.base import MultiViewKeypointDataModule
from mbw.errors import InputError
from mbw.io.ground_truth import FILE_NAME as GT_FILE
from mbw.io.ground_truth import GroundTruth, load_ground_truth
from mbw.sequence import MultiViewSequence
from mbw.skeleton import Skeleton


class MBWZooDataModule(MultiViewKeypointDataModule):
    """Frames from ``root/images``, manual labels from ``root/annot``.

    Args:
        root: the folder in the MBW-Zoo layout.
        skeleton: a skeleton JSON file; default ``root/skeleton.json`` if present, else joints
            named ``j0..``.
        offsets: per-view frame offsets, for views whose recordings start at different times
            (the labels in ``annot/`` are then in the aligned frame numbers).
        sync: a ``sync.json`` from ``mbw sync`` instead of ``offsets``: the offsets and rates (drift)
            come from it (:func:`mbw.sync.frame_indices`) and the labels in ``annot/`` are in each
            view's own frame numbers (as ``mbw import`` writes them), moved to the aligned frames here.
        num_frames: use only this many frames (after the offsets).
        **kwargs: see :class:`~mbw.datamodules.base.MultiViewKeypointDataModule`.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        skeleton: str | None = None,
        offsets: list[int] | None = None,
        num_frames: int | None = None,
        sync: str | None = None,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.root = Path(root)
        self.skeleton_file = skeleton
        if sync is not None and offsets is not None:
            raise InputError(sync, "give either offsets or a sync file, not both")
        self.offsets = offsets
        self.sync = sync
        self.num_frames_limit = num_frames
        self._zoo = None

    def check_layout(self) -> None:
        """Raise a one-line :class:`InputError` unless ``root`` is in the MBW-Zoo layout."""
        if not self.root.is_dir():
            raise InputError(self.root, "data folder not found")
        for sub in ("images", "annot"):
            if not (self.root / sub).is_dir():
                raise InputError(self.root / sub, f"missing '{sub}' folder (MBW-Zoo layout: "
                                 "ROOT/images/CAM_<k>/, ROOT/annot/CAM_<k>.pkl)")

    @property
    def annot_dir(self) -> Path:
        return self.root / "annot"

    @property
    def zoo(self):
        if self._zoo is None:
            from mbw.io.zoo import load_zoo

            self.check_layout()
            self._zoo = load_zoo(self.annot_dir)
        return self._zoo

    def label_source(self) -> str:
        return str(self.annot_dir)

    def load_sequence(self) -> MultiViewSequence:
        self.check_layout()
        if self.sync is not None and self.offsets is None:  # offsets and drift from the sync file
            from mbw.sync import frame_indices, load_sync

            raw = MultiViewSequence.from_folder(self.root / "images", offsets=[0] * self.zoo.num_views)
            self._check_views(raw)
            index = frame_indices(load_sync(self.sync), raw.view_names, [len(s) for s in raw.sources], self.sync)
            return MultiViewSequence(raw.sources, raw.view_names, frame_index=index,
                                     num_frames=self.num_frames_limit)
        seq = MultiViewSequence.from_folder(self.root / "images", offsets=self.offsets,
                                            num_frames=self.num_frames_limit)
        self._check_views(seq)
        return seq

    def _check_views(self, seq: MultiViewSequence) -> None:
        if list(seq.view_names) != list(self.zoo.view_names):
            raise InputError(self.root, f"views in images/ {list(seq.view_names)} do not match "
                             f"views in annot/ {list(self.zoo.view_names)}")

    def load_manual_labels(self) -> tuple[np.ndarray, np.ndarray]:
        W = self.zoo.W_gt
        if self.sync is not None:
            from mbw.sync import align_labels, warn_skipped

            seq = self.sequence if self.sequence is not None else self.load_sequence()
            assert seq.frame_index is not None
            W, skipped = align_labels(W, seq.frame_index)
            warn_skipped(skipped, seq.view_names, self.annot_dir)
        if self.num_frames_limit is not None:
            W = W[: self.num_frames_limit]
        manual = np.isfinite(W).all(-1).any(-1)
        return W, manual

    def load_skeleton(self) -> Skeleton:
        num_joints = self.zoo.W_gt.shape[2]
        path = Path(self.skeleton_file) if self.skeleton_file else self.root / "skeleton.json"
        if path.exists() or self.skeleton_file:
            skel = Skeleton.load(path, num_joints=num_joints)
            if skel.num_joints != num_joints:
                raise InputError(path, f"skeleton has {skel.num_joints} joints but the labels in "
                                 f"{self.annot_dir} have {num_joints}")
            return skel
        return Skeleton.generic(num_joints)

    def load_ground_truth(self) -> GroundTruth | None:
        path = self.root / GT_FILE
        if not path.exists():
            return None
        return load_ground_truth(path, self.sequence.num_frames if self.sequence is not None else None)
