"""Ground truth of a sequence (synthetic scenes, benchmarks): ``ground_truth.npz``, read in one place.

The file holds ``W`` (N, V, P, 2) pixels and optionally ``S`` (N, P, 3), ``visible`` (N, V, P) and
the cameras ``K`` (V, 3, 3), ``R`` (N, V, 3, 3), ``t`` (N, V, 3); synthetic scenes add the manual
frames, boxes and image size. Ground truth is only ever used for evaluation and monitoring.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mbw.errors import InputError

FILE_NAME = "ground_truth.npz"


@dataclass
class GroundTruth:
    """Optional ground truth of a sequence, used only for evaluation and monitoring."""

    W: np.ndarray  # (N, V, P, 2) pixels
    S: np.ndarray | None = None  # (N, P, 3)
    visible: np.ndarray | None = None  # (N, V, P) bool
    proj: np.ndarray | None = None  # (N, V, 3, 4) camera projection matrices K [R | t], when known
    arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False)  # every array of the file


def load_ground_truth(path: str | os.PathLike, num_frames: int | None = None) -> GroundTruth:
    """Read ``path`` (a ``ground_truth.npz``, or a folder holding one), the first ``num_frames``
    frames (default all). A missing or unreadable file, or one without ``W``, is an InputError."""
    path = Path(path)
    if path.is_dir():
        path = path / FILE_NAME
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, ValueError) as exc:
        raise InputError(path, f"not a readable ground-truth .npz ({exc})") from None
    if "W" not in arrays or arrays["W"].ndim != 4 or arrays["W"].shape[-1] != 2:
        raise InputError(path, "ground truth needs an array 'W' (frames, views, joints, 2)")
    n = num_frames
    proj = None
    if all(k in arrays for k in ("K", "R", "t")):
        K, R, t = arrays["K"], arrays["R"][:n], arrays["t"][:n]  # (V,3,3), (N,V,3,3), (N,V,3)
        proj = np.einsum("vij,nvjk->nvik", K, np.concatenate([R, t[..., None]], -1))
    return GroundTruth(
        W=arrays["W"][:n],
        S=arrays["S"][:n] if "S" in arrays else None,
        visible=arrays["visible"][:n] if "visible" in arrays else None,
        proj=proj,
        arrays=arrays,
    )


def load_ground_truth_3d(path: str | os.PathLike, names: list[str] | None = None) -> np.ndarray:
    """3D ground truth (N, P, 3) from a CSV in the layout ``mbw export --format csv3d`` writes
    (``frame, <joint>_x, <joint>_y, <joint>_z, ...``, :func:`mbw.io.csv3d.read_csv3d`), its joints
    in the order of ``names`` (a run's skeleton) when given: the CSV must name the same joints, in
    any order. Anything else is an InputError naming the file."""
    from mbw.io.csv3d import read_csv3d

    S, found = read_csv3d(path)
    if names is None:
        return S
    if sorted(found) != sorted(names) or len(set(found)) != len(found):
        raise InputError(path, f"joints {', '.join(found)} are not the run's joints {', '.join(names)}")
    return S[:, [found.index(n) for n in names]]
