"""Manual labels of ``ROOT/annot/CAM_<k>.pkl`` (``W_GT``), edited one frame at a time.

Every edit is written at once, atomically, for all views together (:func:`mbw.io.zoo.save_zoo`);
the files it replaces are kept under ``ROOT/annot/.history/`` (hard links, so keeping them costs
no copy): the files as they were when the app started, never pruned, and the newest
``history_keep`` later versions. Each frame has a *version*: a digest of
its labels in every view. A write names the version it was based on and is refused with
:class:`VersionConflict` when the frame changed since (another tab, another server), so no edit
is ever overwritten silently. Files changed on disk by someone else are read again before the
next edit. Images are never written.

With a per-view frame index (``mbw label --sync``: views of different lengths aligned by a
``sync.json``), frame ``t`` of the app is frame ``frame_index[v][t]`` of view ``v``, and the files
keep each view's labels in its own frame numbers (as ``mbw import`` writes them and ``mbw fit
--data.sync`` reads them), so labels of frames the aligned span does not show are kept as they are.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic
from mbw.io.zoo import KEY_W_GT, load_zoo, save_zoo, view_files
from mbw.sequence import LABEL_MARGIN, check_inside_image, outside_image
from mbw.skeleton import Skeleton

HISTORY_DIR = ".history"
SELECTION_FILE = "selected_frames.json"


class VersionConflict(Exception):
    """The frame changed since the version the edit was based on (HTTP 409)."""

    def __init__(self, frame: int, current: str) -> None:
        super().__init__(f"frame {frame} was changed elsewhere (another tab?); reload it before editing")
        self.frame, self.current = frame, current


class BadEdit(ValueError):
    """An edit that does not fit the sequence or the skeleton (HTTP 400); nothing is written."""


def frame_version(W: np.ndarray | None) -> str:
    """A short digest of one frame's labels ``W`` (V, P, 2) (NaN and -0.0 normalised)."""
    if W is None:
        return "none"
    a = np.nan_to_num(np.asarray(W, np.float64), nan=np.inf) + 0.0
    return hashlib.sha1(a.tobytes() + str(a.shape).encode()).hexdigest()[:16]


def check_points(W: np.ndarray, sizes: Sequence[tuple[int, int]], num_joints: int,
                 margin: float = LABEL_MARGIN) -> None:
    """``W`` (V, P, 2) must have one row per joint and view and lie inside each view's image
    (:func:`mbw.sequence.outside_image`, the rule every command applies); NaN marks a joint not
    labeled. Raises :class:`BadEdit`."""
    v = len(sizes)
    if W.shape != (v, num_joints, 2):
        raise BadEdit(f"labels must have shape ({v}, {num_joints}, 2) (views, joints, xy), got {W.shape}")
    part = np.isnan(W).any(-1) & ~np.isnan(W).all(-1)
    if part.any():
        raise BadEdit("a joint has one coordinate missing: give both x and y or neither")
    if np.isinf(W).any():
        raise BadEdit("coordinates must be finite numbers or null")
    for k, (w, h) in enumerate(sizes):
        bad = outside_image(W[k], (w, h), margin)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise BadEdit(f"view {k}, joint {j}: ({W[k, j, 0]:.1f}, {W[k, j, 1]:.1f}) lies outside the {w}x{h} image")


class LabelStore:
    """The manual labels of one recording (N frames, V views, P joints), thread-safe.

    ``W`` (L, V, P, 2) float64, the labels in the files' frame numbers (L = ``file_frames``, N
    without a frame index), is None until a skeleton is known (from ``ROOT/skeleton.json``,
    from existing annotation files, or defined in the app with :meth:`set_skeleton`);
    ``frame_index`` (one (N,) index per view) maps the app's frame ``t`` to each view's own frame.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        view_names: Sequence[str],
        num_frames: int,
        image_sizes: Sequence[tuple[int, int]],
        history_keep: int = 20,
        frame_index: Sequence[np.ndarray] | None = None,
        file_frames: int | None = None,
    ) -> None:
        self.root = Path(root)
        self.annot = self.root / "annot"
        self.history = self.annot / HISTORY_DIR
        self.view_names = list(view_names)
        self.num_frames = int(num_frames)
        v = len(self.view_names)
        self.index = (np.tile(np.arange(self.num_frames), (v, 1)) if frame_index is None else
                      np.stack([np.asarray(ix, np.int64)[: self.num_frames] for ix in frame_index]))  # (V, N)
        self.file_frames = int(file_frames) if file_frames is not None else (
            self.num_frames if frame_index is None else int(self.index.max()) + 1)
        self._views = np.arange(v)
        self.sizes: list[tuple[int, int]] = [(int(w), int(h)) for w, h in image_sizes]
        self.history_keep = int(history_keep)
        self.skeleton_path = self.root / "skeleton.json"
        self._lock = threading.RLock()
        self.frames: list[list[dict]] = [[{} for _ in range(self.file_frames)] for _ in self.view_names]
        self.W: np.ndarray | None = None
        self.skeleton: Skeleton | None = None
        self._stamp: dict[str, int] = {}
        self._session_kept = False
        self._load()

    # -- reading ---------------------------------------------------------------------------
    def _paths(self) -> list[Path]:
        return [self.annot / f"{n}.pkl" for n in self.view_names]

    def _disk_stamp(self) -> dict[str, int]:
        out = {}
        for p in self._paths():
            try:
                out[p.name] = p.stat().st_mtime_ns
            except FileNotFoundError:
                out[p.name] = 0
        return out

    def _load(self) -> None:
        skeleton = Skeleton.load(self.skeleton_path) if self.skeleton_path.exists() else None
        has_annot = self.annot.is_dir() and any(p.exists() for p in self._paths())
        if has_annot:
            files = view_files(self.annot)
            names = [p.stem for p in files]
            if names != self.view_names:
                raise InputError(
                    self.annot, f"annotation files are for views {names} but the images have {self.view_names}"
                )
            zoo = load_zoo(self.annot, skeleton)
            if zoo.num_frames != self.file_frames:
                raise InputError(
                    files[0], f"lists {zoo.num_frames} frames but the images have {self.file_frames}"
                )
            self.frames = [[dict(f) for f in view] for view in zoo.frames]
            self.W = zoo.W_gt.astype(np.float64)
            self.skeleton = skeleton or Skeleton.generic(zoo.num_joints)
            for v in range(len(self.view_names)):  # the rule of mbw import and mbw fit
                check_inside_image(self.W[:, v:v + 1], [self.sizes[v]], [self.view_names[v]], files[v],
                                   self.skeleton.names if self.skeleton.num_joints == zoo.num_joints else None)
        elif skeleton is not None:
            self._init_arrays(skeleton)
        self._stamp = self._disk_stamp()

    def _init_arrays(self, skeleton: Skeleton) -> None:
        self.skeleton = skeleton
        self.W = np.full((self.file_frames, len(self.view_names), skeleton.num_joints, 2), np.nan)

    def _aligned(self, W: np.ndarray) -> np.ndarray:
        """Labels in the files' frames (L, V, P, 2) -> the app's frames (N, V, P, 2)."""
        return W[self.index.T, self._views[None, :]]

    def _refresh(self) -> None:
        """Read the files again when someone else changed them since we last read or wrote."""
        if self._disk_stamp() != self._stamp:
            self._load()

    def get(self, frame: int) -> tuple[np.ndarray | None, str]:
        """Labels of ``frame`` (V, P, 2) (None without a skeleton) and their version."""
        self._check_frame(frame)
        with self._lock:
            self._refresh()
            w = None if self.W is None else self.W[self.index[:, frame], self._views].copy()
            return w, frame_version(w)

    def labeled_frames(self) -> list[int]:
        """Frames with at least one labeled joint in some view."""
        with self._lock:
            self._refresh()
            if self.W is None:
                return []
            return np.flatnonzero(np.isfinite(self._aligned(self.W)).all(-1).any((1, 2))).tolist()

    def all_labels(self) -> np.ndarray | None:
        """A copy of all labels (N, V, P, 2), NaN where unlabeled."""
        with self._lock:
            self._refresh()
            return None if self.W is None else self._aligned(self.W)

    def _check_frame(self, frame: int) -> None:
        if not 0 <= int(frame) < self.num_frames:
            raise BadEdit(f"frame {frame} out of range (the video has {self.num_frames} frames)")

    # -- writing ---------------------------------------------------------------------------
    def _keep_history(self) -> None:
        """Keep the files about to be replaced under ``.history/`` (hard links): those of the
        first edit of a session as ``session-<time>/`` (never pruned: the labels as they were
        when the app started), the later ones as ``edit-<time>/`` (the newest ``history_keep``)."""
        existing = [p for p in self._paths() if p.exists()]
        if not existing:
            return
        stamp = time.strftime("%Y%m%d-%H%M%S") + f"-{time.time_ns() % 1_000_000_000:09d}"
        kind = "edit" if self._session_kept else "session"
        dest = self.history / f"{kind}-{stamp}"
        dest.mkdir(parents=True, exist_ok=True)
        for p in existing:
            try:
                os.link(p, dest / p.name)
            except OSError:  # file systems without hard links
                shutil.copy2(p, dest / p.name)
        self._session_kept = True
        versions = sorted(d for d in self.history.glob("edit-*") if d.is_dir())
        for old in versions[: max(0, len(versions) - self.history_keep)]:
            shutil.rmtree(old, ignore_errors=True)

    def put(self, frame: int, W: np.ndarray, version: str) -> str:
        """Replace the labels of ``frame`` with ``W`` (V, P, 2) if it is still at ``version``.

        Returns the new version. Raises :class:`VersionConflict` or :class:`BadEdit`, having
        written nothing.
        """
        self._check_frame(frame)
        W = np.asarray(W, np.float64)
        with self._lock:
            self._refresh()
            if self.W is None or self.skeleton is None:
                raise BadEdit("define the skeleton (joint names) before labeling")
            own = self.index[:, frame]  # each view's own frame shown as this frame
            current = frame_version(self.W[own, self._views])
            if version != current:
                raise VersionConflict(frame, current)
            check_points(W, self.sizes, self.skeleton.num_joints)
            if frame_version(W) == current:
                return current
            for v, view in enumerate(self.frames):
                view[own[v]] = {**view[own[v]], KEY_W_GT: W[v].copy()}
                for i, f in enumerate(view):
                    if KEY_W_GT not in f:
                        view[i] = {**f, KEY_W_GT: self.W[i, v].copy()}
            self._keep_history()
            save_zoo(self.annot, self.view_names, self.frames)
            self.W[own, self._views] = W
            self._stamp = self._disk_stamp()
            return frame_version(W)

    def set_skeleton(self, skeleton: Skeleton) -> None:
        """Save ``skeleton`` to ``ROOT/skeleton.json`` (the old one goes to the history). Its
        joint count may change only while nothing is labeled."""
        with self._lock:
            self._refresh()
            if self.W is not None and skeleton.num_joints != self.W.shape[2] and np.isfinite(self.W).any():
                raise BadEdit(
                    f"the labels have {self.W.shape[2]} joints; a skeleton with {skeleton.num_joints} "
                    "joints would not fit them (rename joints, or add them before labeling)"
                )
            if self.skeleton_path.exists():
                self.history.mkdir(parents=True, exist_ok=True)
                shutil.copy2(self.skeleton_path, self.history / f"skeleton-{time.time_ns()}.json")
            skeleton.save(self.skeleton_path)
            if self.W is None or skeleton.num_joints != self.W.shape[2]:
                self._init_arrays(skeleton)
                self.frames = [[{} for _ in range(self.file_frames)] for _ in self.view_names]
            self.skeleton = skeleton

    # -- the frames picked for labeling ----------------------------------------------------
    def selection(self) -> list[int] | None:
        """The frames the user chose to label (``annot/selected_frames.json``), None if unset."""
        p = self.annot / SELECTION_FILE
        if not p.exists():
            return None
        try:
            frames = json.loads(p.read_text())["frames"]
            return sorted({int(i) for i in frames if 0 <= int(i) < self.num_frames})
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(p, f"not a readable frame selection ({exc})") from None

    def set_selection(self, frames: Sequence[int]) -> list[int]:
        for i in frames:
            self._check_frame(int(i))
        out = sorted({int(i) for i in frames})
        write_text_atomic(self.annot / SELECTION_FILE, json.dumps({"frames": out}) + "\n")
        return out
