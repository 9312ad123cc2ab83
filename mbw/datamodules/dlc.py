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
        sync: a ``sync.json`` from ``mbw sync`` instead of ``offsets``, drift included (view names are
            the videos' stems, or ``CAM_1..``); the CSVs' frame numbers are each view's own and are
            moved to the aligned frames.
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
        if self.sync is not None and self.offsets is None:  # offsets and drift from the sync file
            from mbw.sync import frame_indices, load_sync

            raw = MultiViewSequence.from_paths(self.videos, offsets=[0] * len(self.videos))
            index = frame_indices(load_sync(self.sync), raw.view_names, [len(s) for s in raw.sources], self.sync)
            return MultiViewSequence(raw.sources, raw.view_names, frame_index=index)
        return MultiViewSequence.from_paths(self.videos, offsets=self.offsets)

    def load_skeleton(self) -> Skeleton:
        _, _, bodyparts, _ = read_dlc_csv(self.label_files[0])
        if self.skeleton_file:
            return Skeleton.load(self.skeleton_file, num_joints=len(bodyparts))
        return Skeleton(names=tuple(bodyparts))

    def load_manual_labels(self) -> tuple[np.ndarray, np.ndarray]:
        seq = self.load_sequence() if self.sequence is None else self.sequence
        n = seq.num_frames
        W = np.full((n, len(self.label_files), self.num_joints, 2), np.nan, np.float32)
        skipped = np.zeros(len(self.label_files), np.int64)
        for v, path in enumerate(self.label_files):
            Wv, _, _, index = read_dlc_csv(path, self.skeleton)
            if seq.frame_index is not None:  # from the sync file: the CSV's frames are the view's own
                ix = seq.frame_index[v]
                aligned = {int(i): t for t, i in reversed(list(enumerate(ix)))}
            for row, name in enumerate(index):
                own = frame_number(name, path)
                if seq.frame_index is not None:
                    if own >= len(seq.sources[v]):
                        raise InputError(path, f"row {name!r} is frame {own}, beyond the video's "
                                         f"{len(seq.sources[v])} frames")
                    f = aligned.get(own, -1)
                    skipped[v] += int(f < 0 and ix[0] <= own <= ix[-1])
                else:
                    f = own
                    if f >= n:
                        raise InputError(path, f"row {name!r} is frame {f}, beyond the video's {n} frames")
                if f >= 0:
                    W[f, v] = Wv[row]
        if skipped.any():
            from mbw.sync import warn_skipped

            warn_skipped(skipped, seq.view_names, self.label_source())
        return W, np.any(np.all(np.isfinite(W), axis=-1), axis=-1)

    def label_source(self) -> str:
        return ", ".join(self.label_files)
