"""LabelSet: the few arrays every stage of mbw reads and writes.

===========  ==============  ==========================================================
name         shape           meaning
===========  ==============  ==========================================================
W            (N, V, P, 2)    2D keypoints in full-image pixels, NaN where missing
manual       (N, V) bool     the sample is a manual label (never changed by mbw)
residual     (N, V, P)       per-joint residual under the prior (fraction of box diag)
accepted     (N, V) bool     the sample is in the labeled set
source       (N, V) int8     :class:`Source` of ``W``
S            (N, P, 3)       canonical 3D per frame (up to similarity), NaN if unknown
box          (N, V, 4)       x0, y0, x1, y1 per sample, NaN if unknown
joint_state  (N, V, P) int8  :class:`JointState` of each joint (accepted, corrected, rejected)
likelihood   (N, V, P)       probability that the joint is right, in [0, 1], NaN where missing
===========  ==============  ==========================================================

The joint mask is ``isfinite(W).all(-1)``. The detector trains on the accepted and corrected
joints of accepted samples (:meth:`LabelSet.training_W`); a rejected joint keeps its best guess in
``W`` for the user, flagged. A LabelSet saves itself atomically as one
``.npz`` (arrays) with a JSON sidecar for metadata.
"""

from __future__ import annotations

import enum
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import atomic_paths


class Source(enum.IntEnum):
    """Where a sample's 2D keypoints came from."""

    NONE = 0
    MANUAL = 1
    FLOW = 2
    DETECTOR = 3


class JointState(enum.IntEnum):
    """What selection decided for one joint of one sample."""

    NONE = 0  # missing: no candidate has it
    ACCEPTED = 1  # the candidate's position, trusted (a manual joint is always accepted)
    CORRECTED = 2  # replaced by a better hypothesis (another view, a neighbouring frame, a twin swap)
    REJECTED = 3  # the best guess is kept in W but not trusted (not trained on)


_ARRAYS = ("W", "manual", "residual", "accepted", "source", "S", "box", "joint_state", "likelihood")
_OPTIONAL = ("joint_state", "likelihood")  # a file may lack them: LabelSet() derives them from the samples


@dataclass(init=False)
class LabelSet:
    """The labeled-set arrays for N frames, V views and P joints (see module docstring).

    Only ``W`` and ``manual`` are required; the other arrays default to "nothing known yet"
    (NaN residuals, 3D and boxes; accepted = manual; source MANUAL or NONE).
    """

    W: np.ndarray  # (N, V, P, 2) float32
    manual: np.ndarray  # (N, V) bool
    residual: np.ndarray  # (N, V, P) float32, fraction of the box diagonal
    accepted: np.ndarray  # (N, V) bool
    source: np.ndarray  # (N, V) int8
    S: np.ndarray  # (N, P, 3) float32
    box: np.ndarray  # (N, V, 4) float32
    joint_state: np.ndarray  # (N, V, P) int8 JointState
    likelihood: np.ndarray  # (N, V, P) float32 in [0, 1], NaN where missing
    meta: dict[str, Any]

    def __init__(
        self,
        W: np.ndarray,
        manual: np.ndarray,
        residual: np.ndarray | None = None,
        accepted: np.ndarray | None = None,
        source: np.ndarray | None = None,
        S: np.ndarray | None = None,
        box: np.ndarray | None = None,
        joint_state: np.ndarray | None = None,
        likelihood: np.ndarray | None = None,
        meta: dict[str, Any] | None = None,
    ) -> None:
        self.W = np.asarray(W, dtype=np.float32)
        if self.W.ndim != 4 or self.W.shape[-1] != 2:
            raise ValueError(f"W must be (N, V, P, 2), got {self.W.shape}")
        n, v, p, _ = self.W.shape
        self.manual = np.asarray(manual, dtype=bool).reshape(n, v)
        if residual is None:
            residual = np.full((n, v, p), np.nan, np.float32)
        if accepted is None:
            accepted = self.manual.copy()
        if source is None:
            source = np.where(self.manual, Source.MANUAL, Source.NONE).astype(np.int8)
        if S is None:
            S = np.full((n, p, 3), np.nan, np.float32)
        if box is None:
            box = np.full((n, v, 4), np.nan, np.float32)
        self.residual = np.asarray(residual, np.float32).reshape(n, v, p)
        self.accepted = np.asarray(accepted, bool).reshape(n, v)
        self.source = np.asarray(source, np.int8).reshape(n, v)
        self.S = np.asarray(S, np.float32).reshape(n, p, 3)
        self.box = np.asarray(box, np.float32).reshape(n, v, 4)
        present = self.mask
        if joint_state is None:  # the sample's decision, for every joint it has
            joint_state = np.where(present, np.where(self.accepted[..., None], JointState.ACCEPTED,
                                                     JointState.REJECTED), JointState.NONE)
        self.joint_state = np.asarray(joint_state, np.int8).reshape(n, v, p)
        if likelihood is None:
            likelihood = np.where(present & self.manual[..., None], 1.0, np.nan)
        self.likelihood = np.asarray(likelihood, np.float32).reshape(n, v, p)
        self.meta = {} if meta is None else meta

    # -- shape -------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return self.W.shape[0]

    @property
    def num_views(self) -> int:
        return self.W.shape[1]

    @property
    def num_joints(self) -> int:
        return self.W.shape[2]

    @property
    def mask(self) -> np.ndarray:
        """(N, V, P) bool: the joint is present."""
        return np.isfinite(self.W).all(-1)

    @property
    def trusted(self) -> np.ndarray:
        """(N, V, P) bool: the joint is trained on: accepted or corrected, in an accepted sample."""
        good = np.isin(self.joint_state, (JointState.ACCEPTED, JointState.CORRECTED))
        return self.accepted[..., None] & good & self.mask

    @property
    def complete(self) -> np.ndarray:
        """(N, V) bool: accepted with every joint it has trusted (the MBW-Zoo per-sample flag)."""
        return self.accepted & (self.trusted | ~self.mask).all(-1)

    def training_W(self) -> np.ndarray:
        """(N, V, P, 2) the positions the detector trains on: ``W`` at trusted joints, else NaN."""
        return np.where(self.trusted[..., None], self.W, np.nan).astype(np.float32)

    def labeled_fraction(self) -> np.ndarray:
        """(V,) fraction of frames accepted per view."""
        return self.accepted.mean(0)

    def copy(self) -> LabelSet:
        return LabelSet(**{k: getattr(self, k).copy() for k in _ARRAYS}, meta=dict(self.meta))

    # -- persistence -------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write ``path`` (``.npz``) and ``path.json`` atomically, together."""
        path = Path(path)
        meta = json.dumps(self.meta, indent=1, default=_jsonable) + "\n"
        # both renamed into place only once both are written (a full disk keeps the old pair)
        with atomic_paths([path, path.with_suffix(".json")]) as (tmp, tmp_meta):
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **{k: getattr(self, k) for k in _ARRAYS})
            tmp_meta.write_text(meta, encoding="utf-8")

    @classmethod
    def load(cls, path: str | os.PathLike) -> LabelSet:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in _ARRAYS if k in z.files or k not in _OPTIONAL}
        except FileNotFoundError:
            raise InputError(path, "file not found") from None
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            raise InputError(path, f"not a readable label set ({exc})") from None
        meta_path = path.with_suffix(".json")
        try:
            meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
        except (OSError, ValueError) as exc:
            raise InputError(meta_path, f"not a readable label-set metadata JSON ({exc})") from None
        try:
            return cls(**arrays, meta=meta)
        except ValueError as exc:
            raise InputError(path, f"inconsistent label-set arrays ({exc})") from None


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x)}")
