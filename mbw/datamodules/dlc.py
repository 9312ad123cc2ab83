"""A DataModule for DeepLabCut projects: one video (or frame folder) and one labels CSV per view.

This is also the worked example of adding a data source by subclassing
:class:`~mbw.datamodules.base.MultiViewKeypointDataModule`: three hooks, nothing else.
A CSV's rows are the labeled frames; the frame number is the row index (``12``) or the last
number in an image path (``labeled-data/cam1/img0012.png``).
"""

from __future__ import annotations

import numpy as np

from mbw.datamodules.base import MultiViewKeypointDataModule
from mbw.errors import InputError
from mbw.io.dlc import frame_number, read_dlc_csv
from mbw.sequence import MultiViewSequence
from mbw.skeleton import Skeleton


class DeepLabCutDataModule(MultiViewKeypointDataModule):
    """Views from videos or frame folders, manual labels from DeepLabCut CSVs (one per view).

    Args:
        videos: one video file or frame folder per view, synchronized.
        labels: one DeepLabCut CSV per view, in the same order.
        skeleton: optional skeleton JSON (names must match the CSV bodyparts).
        offsets: per-view frame offsets.
        sync: a ``sync.json`` from ``mbw sync`` instead of ``offsets`` (view names are the videos'
            stems, or ``CAM_1..``); the CSVs' frame numbers are each view's own and are shifted.
        **kwargs: see :class:`~mbw.datamodules.base.MultiViewKeypointDataModule`.
    """

    def __init__(self, videos: list[str], labels: list[str], skeleton: str | None = None,
                 offsets: list[int] | None = None, sync: str | None = None, **kwargs) -> None:
        super().__init__(**kwargs)
        if sync is not None and offsets is not None:
            raise InputError(sync, "give either offsets or a sync file, not both")
        self.sync = sync
        if len(videos) != len(labels):
            raise InputError(labels[0] if labels else None,
                             f"{len(videos)} videos but {len(labels)} label files: give one CSV per view")
        self.videos, self.label_files, self.skeleton_file, self.offsets = videos, labels, skeleton, offsets

    def load_sequence(self) -> MultiViewSequence:
        if self.sync is not None and self.offsets is None:
            from mbw.sync import load_sync, sequence_offsets

            names = MultiViewSequence.from_paths(self.videos, offsets=[0] * len(self.videos)).view_names
            self.offsets = sequence_offsets(load_sync(self.sync), names, self.sync)
        return MultiViewSequence.from_paths(self.videos, offsets=self.offsets)

    def load_skeleton(self) -> Skeleton:
        _, _, bodyparts, _ = read_dlc_csv(self.label_files[0])
        if self.skeleton_file:
            return Skeleton.load(self.skeleton_file, num_joints=len(bodyparts))
        return Skeleton(names=tuple(bodyparts))

    def load_manual_labels(self) -> tuple[np.ndarray, np.ndarray]:
        seq = self.load_sequence() if self.sequence is None else self.sequence
        n = seq.num_frames
        shift = seq.offsets if self.sync is not None else [0] * seq.num_views
        W = np.full((n, len(self.label_files), self.num_joints, 2), np.nan, np.float32)
        for v, path in enumerate(self.label_files):
            Wv, _, _, index = read_dlc_csv(path, self.skeleton)
            for row, name in enumerate(index):
                f = frame_number(name, path) - shift[v]
                if f >= n:
                    raise InputError(path, f"row {name!r} is frame {f}, beyond the video's {n} frames")
                if f >= 0:
                    W[f, v] = Wv[row]
        return W, np.any(np.all(np.isfinite(W), axis=-1), axis=-1)

    def label_source(self) -> str:
        return ", ".join(self.label_files)
