"""MultiViewSequence: V synchronized views of N frames, read lazily from per-view sources.

Frame ``t`` of view ``v`` is frame ``t + offsets[v]`` of that view's source, so per-view
offsets align cameras that started recording at different times and ``num_frames`` trims all
views to a common length. Cameras whose clocks drift (or run at other frame rates) take a
``frame_index`` instead: frame ``t`` of view ``v`` is source frame ``frame_index[v][t]``
(:func:`mbw.sync.frame_indices` builds it from a ``sync.json``). Also :func:`validate_labels`,
which checks a label array against the sequence before any heavy work.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.frames import VIDEO_SUFFIXES, FrameSource, open_source
from mbw.io.zoo import is_view_name, natural_key
from mbw.skeleton import Skeleton


class MultiViewSequence:
    """V views x N synchronized frames; frames are decoded only when asked for."""

    def __init__(
        self,
        sources: Sequence[FrameSource],
        view_names: Sequence[str] | None = None,
        offsets: Sequence[int] | None = None,
        num_frames: int | None = None,
        frame_index: Sequence[np.ndarray] | None = None,
    ) -> None:
        self.sources: list[FrameSource] = list(sources)
        v = len(self.sources)
        if v == 0:
            raise ValueError("a MultiViewSequence needs at least one view")
        names = [f"CAM_{k + 1}" for k in range(v)] if view_names is None else [str(n) for n in view_names]
        if len(names) != v:
            raise ValueError(f"{len(names)} view names for {v} views")
        if len(set(names)) != v:
            raise ValueError(f"view names must be unique, got {names}")
        self._view_names = names
        trim = None
        if frame_index is not None:  # it sets the frames; num_frames then only shortens it
            trim, num_frames, offsets = num_frames, None, None
        aligned = offsets is not None or num_frames is not None or frame_index is not None
        offs = [0] * v if offsets is None else [int(o) for o in offsets]
        if len(offs) != v:
            raise InputError(self.sources[0].path.parent, f"{len(offs)} offsets given for {v} views")
        for src, name, o in zip(self.sources, names, offs, strict=True):
            if o < 0:
                raise InputError(src.path, f"view {name}: offset {o} is negative")
            if len(src) - o <= 0:
                raise InputError(
                    src.path, f"empty view {name}: {len(src)} frames, nothing left after offset {o}"
                )
        self.offsets = offs
        avail = [len(s) - o for s, o in zip(self.sources, offs, strict=True)]
        if num_frames is not None:
            n = int(num_frames)
            short = [i for i, a in enumerate(avail) if a < n]
            if n <= 0 or short:
                i = short[0] if short else 0
                raise InputError(
                    self.sources[i].path,
                    f"view {names[i]} has {avail[i]} frames after offset {offs[i]}, "
                    f"fewer than num_frames={n}",
                )
        elif aligned or len(set(avail)) == 1:
            n = min(avail)
        else:
            odd = next(i for i, a in enumerate(avail) if a != avail[0])
            counts = ", ".join(f"{nm}: {a}" for nm, a in zip(names, avail, strict=True))
            raise InputError(
                self.sources[odd].path,
                f"views have different frame counts ({counts}); align them with a sync file from mbw sync "
                "(mbw fit: --data.sync sync.json, mbw label: --sync sync.json) or, for mbw fit, per-view "
                "--data.offsets (frames to skip at the start of each view) and --data.num_frames",
            )
        self._num_frames = n
        self.frame_index: list[np.ndarray] | None = None
        if frame_index is not None:
            if trim is not None and not 0 < int(trim) <= min(len(ix) for ix in frame_index):
                raise InputError(self.sources[0].path, f"num_frames={trim} but the frame index has "
                                 f"{min(len(ix) for ix in frame_index)} frames")
            self._set_frame_index([np.asarray(ix)[:trim] for ix in frame_index])

    def _set_frame_index(self, frame_index: Sequence[np.ndarray]) -> None:
        index = [np.asarray(ix, np.int64).reshape(-1) for ix in frame_index]
        if len(index) != self.num_views or len({len(ix) for ix in index}) != 1 or not len(index[0]):
            raise ValueError(f"frame_index needs one equally long, non-empty index per view ({self.num_views})")
        for src, name, ix in zip(self.sources, self._view_names, index, strict=True):
            if ix.min() < 0 or ix.max() >= len(src):
                raise InputError(src.path, f"view {name}: frame index {int(ix.max())} beyond its {len(src)} frames"
                                 if ix.max() >= len(src) else f"view {name}: negative frame index")
        self.frame_index = index
        self.offsets = [int(ix[0]) for ix in index]
        self._num_frames = len(index[0])

    def source_index(self, view: int, index: int) -> int:
        """The frame of ``view``'s source shown as frame ``index`` of the sequence."""
        if self.frame_index is not None:
            return int(self.frame_index[view][index])
        return index + self.offsets[view]

    # -- shape ---------------------------------------------------------------------------
    @property
    def num_views(self) -> int:
        return len(self.sources)

    @property
    def num_frames(self) -> int:
        return self._num_frames

    @property
    def view_names(self) -> list[str]:
        return list(self._view_names)

    def __len__(self) -> int:
        return self._num_frames

    def image_size(self, view: int) -> tuple[int, int]:
        """(width, height) of the frames of ``view``."""
        return self.sources[view].size

    def frame(self, view: int, index: int) -> np.ndarray:
        """Frame ``index`` of ``view`` as (H, W, 3) uint8 RGB."""
        if not 0 <= view < self.num_views:
            raise IndexError(f"view {view} out of range for {self.num_views} views")
        if not 0 <= index < self._num_frames:
            raise IndexError(f"frame {index} out of range for {self._num_frames} frames")
        return self.sources[view][self.source_index(view, index)]

    def __repr__(self) -> str:
        return (
            f"MultiViewSequence(views={self._view_names}, frames={self._num_frames}, "
            f"offsets={self.offsets})"
        )

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_paths(
        cls,
        paths: Sequence[str | os.PathLike],
        offsets: Sequence[int] | None = None,
        num_frames: int | None = None,
        view_names: Sequence[str] | None = None,
        frame_index: Sequence[np.ndarray] | None = None,
    ) -> MultiViewSequence:
        """One view per path (a folder of images or a video file).

        View names default to the paths' stems, or ``CAM_1..CAM_V`` when stems repeat.
        """
        files = [Path(p) for p in paths]
        if not files:
            raise ValueError("from_paths needs at least one path")
        if view_names is None:
            stems = [p.stem for p in files]
            unique = len(set(stems)) == len(stems)
            view_names = stems if unique else [f"CAM_{k + 1}" for k in range(len(files))]
        sources = [open_source(p) for p in files]
        return cls(sources, view_names, offsets=offsets, num_frames=num_frames, frame_index=frame_index)

    @classmethod
    def from_folder(
        cls,
        images_dir: str | os.PathLike,
        offsets: Sequence[int] | None = None,
        num_frames: int | None = None,
        view_names: Sequence[str] | None = None,
        frame_index: Sequence[np.ndarray] | None = None,
    ) -> MultiViewSequence:
        """Views from ``images_dir/CAM_<k>/`` image folders or ``images_dir/CAM_<k>.mp4|avi|mov``.

        With ``view_names`` (e.g. from the annotation files) exactly those views are opened
        and a missing one is an :class:`~mbw.errors.InputError` naming it.
        """
        root = Path(images_dir)
        if not root.exists():
            raise InputError(root, "images folder not found")
        if not root.is_dir():
            raise InputError(root, "expected a folder with CAM_<k> view folders or videos")
        found: dict[str, Path] = {}
        for p in root.iterdir():
            name = p.name if p.is_dir() else p.stem
            if not is_view_name(name):
                continue
            if p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES:
                if name in found and found[name].is_dir():
                    continue  # a folder of images wins over a video of the same view
                found[name] = p
        if view_names is None:
            if not found:
                raise InputError(root, "no CAM_<k> view folders or CAM_<k>.mp4/.avi/.mov videos here")
            names = sorted(found, key=natural_key)
        else:
            names = [str(n) for n in view_names]
            for n in names:
                if n not in found:
                    raise InputError(root / n, f"view folder (or {n}.mp4/.avi/.mov video) not found")
        return cls([open_source(found[n]) for n in names], names, offsets=offsets, num_frames=num_frames,
                   frame_index=frame_index)


#: how far outside its image a label may lie, as a fraction of the image size (plus 1 pixel): a
#: click on the border. One rule for every command: ``mbw import``, ``label``, ``fit``, ``track``.
LABEL_MARGIN = 0.02


def outside_image(W: np.ndarray, size: tuple[int, int], margin: float = LABEL_MARGIN) -> np.ndarray:
    """(...) bool: the labels ``W`` (..., 2) that lie outside a ``size`` = (width, height) image by
    more than ``margin`` of its size plus 1 pixel (NaN, a joint not labeled, is never outside)."""
    W = np.asarray(W, np.float64)
    w, h = size
    tol_x, tol_y = 1.0 + margin * w, 1.0 + margin * h
    x, y = W[..., 0], W[..., 1]
    with np.errstate(invalid="ignore"):
        return np.isfinite(W).all(-1) & ((x < -tol_x) | (x > w + tol_x) | (y < -tol_y) | (y > h + tol_y))


def check_inside_image(W: np.ndarray, sizes: Sequence[tuple[int, int]], view_names: Sequence[str],
                       path: str | os.PathLike | None, joint_names: Sequence[str] | None = None,
                       margin: float = LABEL_MARGIN) -> None:
    """InputError naming ``path`` and the first frame, view and joint of ``W`` (N, V, P, 2) whose
    label lies outside its view's image (:func:`outside_image`; ``sizes`` per view)."""
    for j, size in enumerate(sizes):
        bad = outside_image(W[:, j], size, margin)
        if bad.any():
            i, k = np.argwhere(bad)[0]
            joint = f"{k} ({joint_names[k]})" if joint_names is not None else f"{k}"
            raise InputError(path, f"frame {i}, view {view_names[j]}, joint {joint}: label ({W[i, j, k, 0]:.1f}, "
                             f"{W[i, j, k, 1]:.1f}) lies outside the {size[0]}x{size[1]} image "
                             f"({int(bad.sum())} such labels)")


def validate_labels(
    seq: MultiViewSequence,
    W: np.ndarray,
    manual: np.ndarray,
    path: str | os.PathLike,
    skeleton: Skeleton | None = None,
    margin: float = LABEL_MARGIN,
) -> None:
    """Check labels ``W`` (N, V, P, 2) and ``manual`` (N, V) from ``path`` against ``seq``.

    Raises :class:`~mbw.errors.InputError` naming ``path`` when the view count differs, the
    joint count differs from ``skeleton``, a labeled frame lies beyond the video, a label lies
    outside the image by more than ``margin`` (fraction of the image size, plus 1 px), or a
    view has no manual labels.
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 4 or W.shape[-1] != 2:
        raise InputError(path, f"labels must be (frames, views, joints, 2), got shape {W.shape}")
    n, v, p, _ = W.shape
    manual = np.asarray(manual, dtype=bool)
    if manual.shape != (n, v):
        raise InputError(path, f"manual flags have shape {manual.shape}, expected {(n, v)}")
    if v != seq.num_views:
        raise InputError(path, f"labels have {v} views but the video has {seq.num_views} ({seq.view_names})")
    if skeleton is not None and p != skeleton.num_joints:
        raise InputError(path, f"labels have {p} joints but the skeleton has {skeleton.num_joints}")
    present = np.isfinite(W).all(-1)  # (N, V, P)
    labeled = present.any(-1)  # (N, V)
    if n > seq.num_frames and labeled[seq.num_frames :].any():
        i, j = np.argwhere(labeled[seq.num_frames :])[0]
        raise InputError(
            path,
            f"frame {seq.num_frames + i} of view {seq.view_names[j]} is labeled "
            f"but the video has only {seq.num_frames} frames",
        )
    names = seq.view_names
    check_inside_image(W, [seq.image_size(j) for j in range(v)], names, path,
                       skeleton.names if skeleton is not None else None, margin)
    manual_labeled = (manual & labeled).any(0)  # (V,)
    if not manual_labeled.all():
        j = int(np.flatnonzero(~manual_labeled)[0])
        raise InputError(path, f"view {names[j]} has no manual labels (every view needs at least one)")


def all_samples(num_frames: int, num_views: int, views: Sequence[int] | None = None) -> np.ndarray:
    """(N * V', 2) int (frame, view) for every frame of the given views (default all)."""
    views = list(range(num_views)) if views is None else list(views)
    f, vw = np.meshgrid(np.arange(num_frames), np.asarray(views), indexing="ij")
    return np.stack([f.ravel(), vw.ravel()], 1).astype(np.int64)
