"""3D keypoints per frame as CSV: ``frame, <joint>_x, <joint>_y, <joint>_z, ...``, one row per
frame, empty cells where a frame has no 3D. Coordinates are mbw's canonical frame (up to scale)."""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic


def write_csv3d(path: str | os.PathLike, S: np.ndarray, names: list[str]) -> Path:
    """Write ``S`` (N, P, 3) with joint ``names`` atomically."""
    S = np.asarray(S, np.float64)
    if S.ndim != 3 or S.shape[-1] != 3 or S.shape[1] != len(names):
        raise ValueError(f"S must be (N, {len(names)}, 3), got {S.shape}")
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(["frame"] + [f"{nm}_{c}" for nm in names for c in "xyz"])
    for i, row in enumerate(S.reshape(len(S), -1)):
        out.writerow([i] + ["" if not math.isfinite(x) else format(x, ".9g") for x in row])
    write_text_atomic(path, buf.getvalue())
    return Path(path)


def read_csv3d(path: str | os.PathLike) -> tuple[np.ndarray, list[str]]:
    """Read a file written by :func:`write_csv3d`: ``S`` (N, P, 3) float32 and the joint names."""
    path = Path(path)
    try:
        rows = list(csv.reader(io.StringIO(path.read_text(encoding="utf-8"))))
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(path, f"not a readable CSV ({exc})") from None
    if not rows or not rows[0] or rows[0][0] != "frame" or (len(rows[0]) - 1) % 3:
        raise InputError(path, "not a 3D keypoint CSV: header must be frame, <joint>_x, <joint>_y, <joint>_z, ...")
    head = rows[0][1:]
    names = [h[:-2] for h in head[::3]]
    if any(head[3 * k + c] != f"{nm}_{'xyz'[c]}" for k, nm in enumerate(names) for c in range(3)):
        raise InputError(path, "not a 3D keypoint CSV: columns must come as <joint>_x, <joint>_y, <joint>_z")
    S = np.full((len(rows) - 1, len(names), 3), np.nan, np.float32)
    for r, row in enumerate(rows[1:]):
        if len(row) != len(head) + 1:
            raise InputError(path, f"row {r + 2} has {len(row)} cells, expected {len(head) + 1}")
        try:
            S[r] = np.array([float(x) if x.strip() else np.nan for x in row[1:]]).reshape(-1, 3)
        except ValueError:
            raise InputError(path, f"row {r + 2}: a cell is not a number") from None
    return S, names
