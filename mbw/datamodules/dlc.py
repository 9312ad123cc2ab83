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
        **kwargs: see :class:`~mbw.datamodules.base.MultiViewKeypointDataModule`.
    """

    def __init__(self, videos: list[str], labels: list[str], skeleton: str | None = None,
                 offsets: list[int] | None = None, **kwargs) -> None:
        super().__init__(**kwargs)
        if len(videos) != len(labels):
            raise InputError(labels[0] if labels else None,
                             f"{len(videos)} videos but {len(labels)} label files: give one CSV per view")
        self.videos, self.label_files, self.skeleton_file, self.offsets = videos, labels, skeleton, offsets

    def load_sequence(self) -> MultiViewSequence:
        return MultiViewSequence.from_paths(self.videos, offsets=self.offsets)

    def load_skeleton(self) -> Skeleton:
        _, _, bodyparts, _ = read_dlc_csv(self.label_files[0])
        if self.skeleton_file:
            return Skeleton.load(self.skeleton_file, num_joints=len(bodyparts))
        return Skeleton(names=tuple(bodyparts))

    def load_manual_labels(self) -> tuple[np.ndarray, np.ndarray]:
        n = self.load_sequence().num_frames if self.sequence is None else self.sequence.num_frames
        W = np.full((n, len(self.label_files), self.num_joints, 2), np.nan, np.float32)
        for v, path in enumerate(self.label_files):
            Wv, _, _, index = read_dlc_csv(path, self.skeleton)
            for row, name in enumerate(index):
                f = frame_number(name, path)
                if f >= n:
                    raise InputError(path, f"row {name!r} is frame {f}, beyond the video's {n} frames")
                W[f, v] = Wv[row]
        return W, np.any(np.all(np.isfinite(W), axis=-1), axis=-1)

    def label_source(self) -> str:
        return ", ".join(self.label_files)
