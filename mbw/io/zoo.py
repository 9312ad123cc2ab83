"""MBW-Zoo annotations: ``annot/CAM_<k>.pkl``, one list of per-frame dicts per view.

Each frame dict may hold ``W_GT`` (P, 2; NaN rows where unlabeled), ``W_Predictions`` (P, 2;
the older key ``W_Pred`` is read as ``W_Predictions``), ``S_Pred`` (P, 3), ``BBox`` (4,: x0, y0,
x1, y1) and ``confidence`` (bool); ``S_GT`` (P, 3) where a data set has 3D ground truth. Other
keys are kept untouched in :attr:`ZooLabels.frames`. Files are read with
:mod:`mbw.io.safe_pickle` only and written atomically.
"""

from __future__ import annotations

import os
import pickle
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import atomic_path, atomic_paths
from mbw.io.safe_pickle import safe_load
from mbw.skeleton import Skeleton

KEY_W_GT = "W_GT"
KEY_W_PRED = "W_Predictions"
KEY_W_PRED_OLD = "W_Pred"
KEY_S_PRED = "S_Pred"
KEY_S_GT = "S_GT"
KEY_BBOX = "BBox"
KEY_CONFIDENCE = "confidence"
KEY_UNCERTAINTY = "uncertainty"
KEY_JOINT_TRUSTED = "joint_trusted"  # (P,) bool: the joint is trusted (accepted or corrected)
KEY_LIKELIHOOD = "likelihood"  # (P,) float in [0, 1]: probability that the joint is right
KEY_SOURCE_SCORE = "source_score"  # (P,) float: the importing tool's own score (SLEAP's), not a probability
KEY_W_REPROJ = "W_Reprojected"
KEY_W_DENOISED = "W_Denoised"
KEY_CAMERA_R = "Camera_R"
KEY_CAMERA_S = "Camera_s"
KEY_CAMERA_T = "Camera_t"

#: the name of one view's folder, video or annotation file (without suffix): ``CAM_<k>``
VIEW_NAME = re.compile(r"^CAM_(\d+)$")


def is_view_name(name: str) -> bool:
    """Whether ``name`` (a folder, or a file's stem) names a view of the MBW-Zoo layout."""
    return VIEW_NAME.match(name) is not None


def natural_key(name: str) -> list[Any]:
    """Sort key that orders embedded integers numerically (``CAM_2`` before ``CAM_10``)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _to_float_array(value: Any) -> Any:
    """Numeric arrays (and numeric lists/tuples) become float arrays; others pass through."""
    if isinstance(value, list | tuple) and value:
        try:
            arr = np.asarray(value)
        except ValueError:  # ragged
            return value
        return arr.astype(np.float64) if arr.dtype.kind in "iuf" else value
    if isinstance(value, np.ndarray) and value.dtype.kind in "iu":
        return value.astype(np.float64)
    return value


def read_view(path: str | os.PathLike) -> list[dict]:
    """Read one view's ``CAM_<k>.pkl``: a list with one dict per frame.

    Numeric arrays are converted to float arrays and ``W_Pred`` is renamed ``W_Predictions``.
    Raises :class:`~mbw.errors.InputError` (or ``UnsafePickleError``) naming the file.
    """
    path = Path(path)
    payload = safe_load(path)
    if not isinstance(payload, list):
        raise InputError(path, f"expected a list with one dict per frame, got {type(payload).__name__}")
    frames: list[dict] = []
    for i, item in enumerate(payload):
        if not isinstance(item, dict):
            raise InputError(path, f"frame {i} is a {type(item).__name__}, expected a dict")
        frame = {str(k): _to_float_array(v) for k, v in item.items()}
        if KEY_W_PRED_OLD in frame and KEY_W_PRED not in frame:
            frame[KEY_W_PRED] = frame.pop(KEY_W_PRED_OLD)
        frames.append(frame)
    return frames


def write_view(path: str | os.PathLike, frames: Sequence[dict]) -> None:
    """Write one view's frame dicts to ``path`` atomically (pickle protocol 4)."""
    with atomic_path(path) as tmp:
        _dump_view(tmp, frames)


def _dump_view(path: Path, frames: Sequence[dict]) -> None:
    frames = list(frames)
    for i, f in enumerate(frames):
        if not isinstance(f, dict):
            raise TypeError(f"frame {i} is a {type(f).__name__}, expected a dict")
    with open(path, "wb") as fh:
        pickle.dump(frames, fh, protocol=4)


@dataclass
class ZooLabels:
    """The arrays of an MBW-Zoo ``annot`` folder (N frames, V views, P joints).

    ``frames`` holds the raw per-view dicts as read; the arrays are float32 with NaN where a
    frame lacks the key (``confidence`` is bool, False where absent).
    """

    view_names: list[str]
    frames: list[list[dict]]
    W_gt: np.ndarray  # (N, V, P, 2)
    W_pred: np.ndarray | None = None  # (N, V, P, 2)
    S_pred: np.ndarray | None = None  # (N, V, P, 3)
    bbox: np.ndarray | None = None  # (N, V, 4) x0, y0, x1, y1
    confidence: np.ndarray | None = None  # (N, V) bool
    S_gt: np.ndarray | None = None  # (N, V, P, 3) from ``S_GT`` (real-data sets carry it)

    @property
    def num_frames(self) -> int:
        return self.W_gt.shape[0]

    @property
    def num_views(self) -> int:
        return self.W_gt.shape[1]

    @property
    def num_joints(self) -> int:
        return self.W_gt.shape[2]

    @property
    def manual(self) -> np.ndarray:
        """(N, V) bool: the sample has at least one finite ground-truth joint."""
        return np.isfinite(self.W_gt).all(-1).any(-1)


def view_files(annot_dir: str | os.PathLike) -> list[Path]:
    """The ``CAM_<k>.pkl`` files of ``annot_dir`` in natural order; InputError if none."""
    annot_dir = Path(annot_dir)
    if not annot_dir.exists():
        raise InputError(annot_dir, "annotation folder not found")
    if not annot_dir.is_dir():
        raise InputError(annot_dir, "expected a folder of CAM_<k>.pkl files, got a file")
    files = [p for p in annot_dir.glob("CAM_*.pkl") if p.is_file() and is_view_name(p.stem)]
    if not files:
        raise InputError(annot_dir, "no CAM_<k>.pkl annotation files in this folder")
    return sorted(files, key=lambda p: natural_key(p.name))


def _stack_key(
    per_view: list[list[dict]], files: list[Path], key: str, trailing: tuple[int, ...], n: int
) -> np.ndarray | None:
    """Stack ``key`` into (N, V, *trailing) float32, NaN where absent; None if never present."""
    if not any(key in f for frames in per_view for f in frames):
        return None
    out = np.full((n, len(per_view), *trailing), np.nan, np.float32)
    for v, frames in enumerate(per_view):
        for i, f in enumerate(frames):
            value = f.get(key)
            if value is None:
                continue
            try:
                arr = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise InputError(files[v], f"frame {i}: '{key}' is not a numeric array") from None
            if arr.size == 0:
                continue
            if arr.size != int(np.prod(trailing)):
                raise InputError(
                    files[v], f"frame {i}: '{key}' has shape {arr.shape}, expected {trailing}"
                )
            out[i, v] = arr.reshape(trailing)
    return out


def _joint_count(frames: list[dict], path: Path) -> int | None:
    """The joint count of one view from its ``W_GT`` arrays; InputError if they disagree."""
    count: int | None = None
    for i, f in enumerate(frames):
        w = f.get(KEY_W_GT)
        if w is None:
            continue
        arr = np.asarray(w)
        if arr.size == 0:
            continue
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise InputError(path, f"frame {i}: '{KEY_W_GT}' has shape {arr.shape}, expected (P, 2)")
        if count is None:
            count = arr.shape[0]
        elif arr.shape[0] != count:
            raise InputError(
                path, f"frame {i}: '{KEY_W_GT}' has {arr.shape[0]} joints, earlier frames have {count}"
            )
    return count


def stack_likelihood(zoo: ZooLabels, files: list[Path]) -> np.ndarray | None:
    """(N, V, P) float32 the frames' per-joint ``likelihood`` (NaN where a frame has none), None
    when no frame has one; a malformed one is an InputError naming its file (``files``, one per view)."""
    return _stack_key(zoo.frames, files, KEY_LIKELIHOOD, (zoo.num_joints,), zoo.num_frames)


def load_zoo(annot_dir: str | os.PathLike, skeleton: Skeleton | None = None) -> ZooLabels:
    """Read every ``CAM_<k>.pkl`` of ``annot_dir`` into a :class:`ZooLabels`.

    All views must have the same number of frames and joints (and the skeleton's joint count
    when ``skeleton`` is given); otherwise an :class:`~mbw.errors.InputError` names the file.
    """
    files = view_files(annot_dir)
    per_view = [read_view(p) for p in files]
    counts = [len(f) for f in per_view]
    if len(set(counts)) != 1:
        detail = ", ".join(f"{p.stem}: {c}" for p, c in zip(files, counts, strict=True))
        bad = files[next(i for i, c in enumerate(counts) if c != counts[0])]
        raise InputError(bad, f"views have different frame counts ({detail})")
    n = counts[0]
    if n == 0:
        raise InputError(files[0], "the annotation list is empty (no frames)")
    num_joints: int | None = None
    first: Path | None = None
    for p, frames in zip(files, per_view, strict=True):
        c = _joint_count(frames, p)
        if c is None:
            continue
        if num_joints is None:
            num_joints, first = c, p
        elif c != num_joints:
            assert first is not None  # set together with num_joints
            raise InputError(p, f"has {c} joints but {first.name} has {num_joints}")
    if skeleton is not None:
        if num_joints is not None and num_joints != skeleton.num_joints:
            raise InputError(
                first, f"has {num_joints} joints but the skeleton has {skeleton.num_joints}"
            )
        num_joints = skeleton.num_joints
    if num_joints is None:
        raise InputError(files[0], f"no frame of any view has a '{KEY_W_GT}' array")
    pj = num_joints
    W_gt = _stack_key(per_view, files, KEY_W_GT, (pj, 2), n)
    assert W_gt is not None
    conf = None
    if any(KEY_CONFIDENCE in f for frames in per_view for f in frames):
        conf = np.zeros((n, len(files)), bool)
        for v, frames in enumerate(per_view):
            for i, f in enumerate(frames):
                c = f.get(KEY_CONFIDENCE)
                if c is None:
                    continue
                try:
                    flat = np.asarray(c, dtype=np.float64).reshape(-1)
                except (TypeError, ValueError):
                    raise InputError(files[v], f"frame {i}: '{KEY_CONFIDENCE}' is not a bool") from None
                conf[i, v] = bool(flat.size and flat[0] > 0.5)
    return ZooLabels(
        view_names=[f.stem for f in files],
        frames=per_view,
        W_gt=W_gt,
        W_pred=_stack_key(per_view, files, KEY_W_PRED, (pj, 2), n),
        S_pred=_stack_key(per_view, files, KEY_S_PRED, (pj, 3), n),
        bbox=_stack_key(per_view, files, KEY_BBOX, (4,), n),
        confidence=conf,
        S_gt=_stack_key(per_view, files, KEY_S_GT, (pj, 3), n),
    )


def make_frames(
    W_gt: np.ndarray,
    W_pred: np.ndarray | None = None,
    S_pred: np.ndarray | None = None,
    bbox: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
) -> list[list[dict]]:
    """Build per-view frame dicts from arrays: ``W_gt`` (N, V, P, 2), ``W_pred`` (N, V, P, 2),
    ``S_pred`` (N, V, P, 3) or (N, P, 3) (shared by all views), ``bbox`` (N, V, 4),
    ``confidence`` (N, V) bool. Returns V lists of N dicts, ready for :func:`save_zoo`."""
    W_gt = np.asarray(W_gt, np.float64)
    n, v = W_gt.shape[:2]
    if S_pred is not None and np.ndim(S_pred) == 3:
        S_pred = np.broadcast_to(np.asarray(S_pred)[:, None], (n, v, *np.shape(S_pred)[1:]))
    out: list[list[dict]] = []
    for j in range(v):
        frames = []
        for i in range(n):
            d: dict[str, Any] = {KEY_W_GT: W_gt[i, j].copy()}
            if W_pred is not None:
                d[KEY_W_PRED] = np.asarray(W_pred[i, j], np.float64).copy()
            if S_pred is not None:
                d[KEY_S_PRED] = np.asarray(S_pred[i, j], np.float64).copy()
            if bbox is not None:
                d[KEY_BBOX] = np.asarray(bbox[i, j], np.float64).copy()
            if confidence is not None:
                d[KEY_CONFIDENCE] = bool(confidence[i, j])
            frames.append(d)
        out.append(frames)
    return out


def save_zoo(
    out_dir: str | os.PathLike, view_names: Sequence[str], frames: Sequence[Sequence[dict]]
) -> list[Path]:
    """Write ``out_dir/<view_name>.pkl`` for every view atomically; returns the paths.

    All views are written to temporary files first and renamed into place only when every
    one was written, so a failure (a full disk) leaves the previous set of files as it was.
    """
    if len(view_names) != len(frames):
        raise ValueError(f"{len(view_names)} view names for {len(frames)} views of frames")
    counts = {len(f) for f in frames}
    if len(counts) > 1:
        raise ValueError(f"views have different frame counts: {sorted(counts)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{name}.pkl" for name in view_names]
    with atomic_paths(paths) as tmps:
        for tmp, view in zip(tmps, frames, strict=True):
            _dump_view(tmp, view)
    return paths
