"""DeepLabCut CSV keypoints: one file per view, read and written with the ``csv`` module.

The layout is three header rows (``scorer``, ``bodyparts``, ``coords``; multi-animal files add
an ``individuals`` row) followed by one row per frame. The first column(s) hold the frame index
or the image path (DeepLabCut >= 2.2 ``CollectedData`` files split the path over three
columns); then ``x, y[, likelihood]`` per bodypart. Empty cells mean a missing joint.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic
from mbw.skeleton import Skeleton

_COORDS = ("x", "y", "likelihood")
_HEADERS = ("scorer", "individuals", "bodyparts", "coords")
_ColumnSpec = tuple[int, int, int | None]  # x column, y column, likelihood column (or None)


def _read_rows(path: Path) -> list[list[str]]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read as a text CSV ({exc})") from None
    return [row for row in csv.reader(io.StringIO(text)) if any(c.strip() for c in row)]


def _parse_header(path: Path, rows: list[list[str]]) -> tuple[int, int, list[str], list[_ColumnSpec]]:
    """Return (header rows, index columns, bodypart names, (x col, y col, likelihood col) each)."""
    heads: dict[str, list[str]] = {}
    h = 0
    while h < len(rows) and rows[h] and rows[h][0].strip().lower() in _HEADERS:
        heads[rows[h][0].strip().lower()] = [c.strip() for c in rows[h]]
        h += 1
    for need in ("scorer", "bodyparts", "coords"):
        if need not in heads:
            raise InputError(
                path, f"not a DeepLabCut CSV: header row '{need}' missing (expected scorer/bodyparts/coords)"
            )
    coords, parts = heads["coords"], heads["bodyparts"]
    inds = heads.get("individuals")
    if inds is not None:
        animals = sorted({c for c in inds[1:] if c and c.lower() != "single"})
        if len(animals) > 1:
            raise InputError(path, f"multi-animal DeepLabCut file (individuals {', '.join(animals)}): mbw "
                             "labels one animal; keep one individual's columns")
    first = next((j for j in range(1, len(coords)) if coords[j].lower() in _COORDS), None)
    if first is None:
        raise InputError(path, "malformed DeepLabCut header: the coords row has no x/y/likelihood columns")
    if len(parts) < len(coords) or (inds is not None and len(inds) < len(coords)):
        raise InputError(path, "malformed DeepLabCut header: header rows have different lengths")
    names: list[str] = []
    cols: dict[str, dict[str, int]] = {}
    for j in range(first, len(coords)):
        c = coords[j].lower()
        if c not in _COORDS:
            raise InputError(path, f"malformed DeepLabCut header: column {j + 1} has coords '{coords[j]}'")
        name = parts[j] if not inds or not inds[j] or inds[j] == "single" else f"{inds[j]}/{parts[j]}"
        if not parts[j]:
            raise InputError(path, f"malformed DeepLabCut header: column {j + 1} has no bodypart name")
        if name not in cols:
            cols[name] = {}
            names.append(name)
        if c in cols[name]:
            raise InputError(path, f"malformed DeepLabCut header: bodypart '{name}' has two '{c}' columns")
        cols[name][c] = j
    spec = []
    for name in names:
        if "x" not in cols[name] or "y" not in cols[name]:
            raise InputError(path, f"malformed DeepLabCut header: bodypart '{name}' lacks an x or y column")
        spec.append((cols[name]["x"], cols[name]["y"], cols[name].get("likelihood")))
    return h, first, names, spec


def _number(path: Path, row: int, col: int, cell: str) -> float:
    cell = cell.strip()
    if not cell or cell.lower() == "nan":
        return math.nan
    try:
        return float(cell)
    except ValueError:
        raise InputError(path, f"row {row + 1}, column {col + 1}: '{cell}' is not a number") from None


def _h5_rows(path: Path) -> list[list[str]]:
    """The rows of a DeepLabCut ``.h5`` (a pandas HDF table, read with pandas + PyTables from the
    ``io`` extra) as they would be in its CSV, so both go through one parser.

    PyTables can crash the interpreter (a segmentation fault) on a damaged file, so the table is
    read in a child process: a crash there becomes an InputError naming the file.
    """
    import concurrent.futures
    import multiprocessing

    if not path.is_file():
        raise InputError(path, "file not found" if not path.exists() else "expected a .h5 file, got a folder")
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head != b"\x89HDF\r\n\x1a\n":
        raise InputError(path, "not a readable DeepLabCut .h5 (not an HDF5 file)")
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        try:
            return pool.submit(_h5_rows_here, str(path)).result()
        except concurrent.futures.process.BrokenProcessPool:
            raise InputError(path, "not a readable DeepLabCut .h5 (the HDF5 reader crashed on it: "
                             "damaged or truncated?)") from None


def _h5_rows_here(filename: str) -> list[list[str]]:
    """:func:`_h5_rows` in this process (the child's side)."""
    path = Path(filename)
    try:
        import pandas as pd
    except ImportError:
        raise InputError(path, "reading DeepLabCut .h5 needs pandas and PyTables: pip install 'mbw[io]'") from None
    try:
        df = pd.read_hdf(path)
    except ImportError:
        raise InputError(path, "reading DeepLabCut .h5 needs PyTables: pip install 'mbw[io]'") from None
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except Exception as exc:  # noqa: BLE001 - PyTables/HDF5 raise many types for a damaged file
        raise InputError(path, f"not a readable DeepLabCut .h5 ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:160]})") from None
    if not isinstance(df, pd.DataFrame) or df.columns.nlevels not in (3, 4):
        raise InputError(path, "not a DeepLabCut .h5: expected a table with scorer/bodyparts/coords columns")
    levels = ["scorer", "bodyparts", "coords"] if df.columns.nlevels == 3 else [
        "scorer", "individuals", "bodyparts", "coords"]
    n_index = df.index.nlevels
    rows = [[name] * n_index + [str(c[lv]) for c in df.columns] for lv, name in enumerate(levels)]
    for key, values in zip(df.index, df.to_numpy(), strict=True):
        keys = list(key) if isinstance(key, tuple) else [key]
        try:
            cells = ["" if not math.isfinite(float(x)) else repr(float(x)) for x in values]
        except (TypeError, ValueError):
            raise InputError(path, f"row {key!r} holds values that are not numbers") from None
        rows.append([str(k) for k in keys] + cells)
    return rows


def read_dlc_csv(
    path: str | os.PathLike, skeleton: Skeleton | None = None, pcutoff: float | None = None
) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    """Read one DeepLabCut labels file: a CSV, or the ``.h5`` DeepLabCut writes beside it.

    Returns ``W`` (N, P, 2) float32 (NaN where missing), ``likelihood`` (N, P) float32 (1 where
    the file has no likelihood column and the joint is present, NaN where missing), the
    bodypart names and the row index (frame number or image path). With ``pcutoff`` joints
    whose likelihood is below it become NaN. With ``skeleton`` the bodypart count must match;
    when the names are the skeleton's names in another order, columns are reordered to it.
    """
    path = Path(path)
    rows = _h5_rows(path) if path.suffix.lower() in (".h5", ".hdf5") else _read_rows(path)
    h, first, names, spec = _parse_header(path, rows)
    body = rows[h:]
    n, p = len(body), len(names)
    W = np.full((n, p, 2), np.nan, np.float32)
    lik = np.full((n, p), np.nan, np.float32)
    index: list[str] = []
    width = max(max(s[0], s[1], s[2] or 0) for s in spec) + 1
    for i, row in enumerate(body):
        if len(row) < width:
            row = row + [""] * (width - len(row))
        index.append("/".join(c.strip() for c in row[:first] if c.strip()))
        for k, (cx, cy, cl) in enumerate(spec):
            x, y = _number(path, h + i, cx, row[cx]), _number(path, h + i, cy, row[cy])
            if math.isfinite(x) and math.isfinite(y):
                W[i, k] = (x, y)
                lik[i, k] = 1.0 if cl is None else _number(path, h + i, cl, row[cl])
    if pcutoff is not None:
        with np.errstate(invalid="ignore"):
            low = ~(lik >= pcutoff)
        W[low] = np.nan
    if skeleton is not None:
        if p != skeleton.num_joints:
            raise InputError(path, f"has {p} bodyparts but the skeleton has {skeleton.num_joints}")
        if set(names) == set(skeleton.names) and names != list(skeleton.names):
            order = [names.index(s) for s in skeleton.names]
            W, lik, names = W[:, order], lik[:, order], list(skeleton.names)
    return W, lik, names, index


def read_dlc_views(
    paths: Sequence[str | os.PathLike], skeleton: Skeleton | None = None, pcutoff: float | None = None
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Read one CSV per view into ``W`` (N, V, P, 2), ``likelihood`` (N, V, P) and bodyparts.

    All views must list the same bodyparts and the same number of rows.
    """
    if not paths:
        raise ValueError("read_dlc_views needs at least one CSV")
    Ws: list[np.ndarray] = []
    liks: list[np.ndarray] = []
    names0: list[str] | None = None
    for p in paths:
        W, lik, names, _ = read_dlc_csv(p, skeleton, pcutoff)
        if names0 is None:
            names0 = names
        elif set(names) != set(names0):
            raise InputError(p, f"bodyparts {names} differ from {Path(paths[0]).name}'s {names0}")
        elif names != names0:
            order = [names.index(s) for s in names0]
            W, lik = W[:, order], lik[:, order]
        if Ws and len(W) != len(Ws[0]):
            raise InputError(p, f"has {len(W)} frames but {Path(paths[0]).name} has {len(Ws[0])}")
        Ws.append(W)
        liks.append(lik)
    assert names0 is not None
    return np.stack(Ws, 1), np.stack(liks, 1), names0


def frame_number(index: str, path: str) -> int:
    """The frame number of a DeepLabCut row index (an integer or an image path)."""
    nums = re.findall(r"\d+", str(index).replace("\\", "/").split("/")[-1])
    if not nums:
        raise InputError(path, f"cannot tell the frame number of row {index!r}")
    return int(nums[-1])


def _fmt(x: float) -> str:
    return "" if not math.isfinite(x) else format(x, ".9g")  # 9 digits round-trip float32


def _table(W: np.ndarray, likelihood: np.ndarray | None, bodyparts: Sequence[str],
           index: Sequence[str | int] | None) -> tuple[np.ndarray, np.ndarray, list[str | int]]:
    """Checked (N, P, 2) positions, (N, P) likelihoods (1 where present when None) and the row
    index (default ``0..N-1``) of a DeepLabCut table."""
    W = np.asarray(W, np.float64)
    if W.ndim != 3 or W.shape[-1] != 2:
        raise ValueError(f"W must be (N, P, 2), got {W.shape}")
    n, p, _ = W.shape
    if len(bodyparts) != p:
        raise ValueError(f"{len(bodyparts)} bodypart names for {p} joints")
    if likelihood is None:
        lik = np.where(np.isfinite(W).all(-1), 1.0, np.nan)
    else:
        lik = np.asarray(likelihood, np.float64).reshape(n, p)
    rows: list[str | int] = list(range(n)) if index is None else list(index)
    if len(rows) != n:
        raise ValueError(f"{len(rows)} index entries for {n} frames")
    return W, lik, rows


def write_dlc_csv(
    path: str | os.PathLike,
    W: np.ndarray,
    likelihood: np.ndarray | None,
    bodyparts: Sequence[str],
    scorer: str = "mbw",
    index: Sequence[str | int] | None = None,
    with_likelihood: bool = True,
) -> None:
    """Write ``W`` (N, P, 2) and ``likelihood`` (N, P) as a DeepLabCut CSV, atomically.

    Missing joints (NaN) are written as empty cells. ``likelihood=None`` writes 1 for present
    joints. ``index`` (frame numbers or image paths) defaults to ``0..N-1``.
    ``with_likelihood=False`` writes ``x, y`` only, as DeepLabCut writes its human labels
    (``CollectedData_<scorer>``); network outputs have the ``likelihood`` column.
    """
    W, lik, index = _table(W, likelihood, bodyparts, index)
    n, p, _ = W.shape
    coords = _COORDS if with_likelihood else _COORDS[:2]
    present = np.isfinite(W).all(-1)
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow(["scorer"] + [scorer] * (len(coords) * p))
    out.writerow(["bodyparts"] + [b for b in bodyparts for _ in coords])
    out.writerow(["coords"] + list(coords) * p)
    for i in range(n):
        cells = [str(index[i])]
        for k in range(p):
            cells += [_fmt(W[i, k, 0]), _fmt(W[i, k, 1])] if present[i, k] else ["", ""]
            if with_likelihood:
                cells.append(_fmt(lik[i, k]))
        out.writerow(cells)
    write_text_atomic(path, buf.getvalue())


def write_dlc_h5(
    path: str | os.PathLike,
    W: np.ndarray,
    likelihood: np.ndarray | None,
    bodyparts: Sequence[str],
    scorer: str = "mbw",
    index: Sequence[str | int] | None = None,
    with_likelihood: bool = True,
) -> None:
    """Write the same table as :func:`write_dlc_csv` as DeepLabCut's ``.h5`` (pandas HDF,
    key ``df_with_missing``), atomically. Needs pandas and PyTables (the ``io`` extra)."""
    import pandas as pd

    from mbw.io.atomic import atomic_path

    named = index is not None
    W, lik, index = _table(W, likelihood, bodyparts, index)
    n, p, _ = W.shape
    coords = _COORDS if with_likelihood else _COORDS[:2]
    data = np.stack([W[..., 0], W[..., 1], lik][:len(coords)], -1).reshape(n, len(coords) * p)
    columns = pd.MultiIndex.from_product([[scorer], list(bodyparts), list(coords)],
                                         names=["scorer", "bodyparts", "coords"])
    rows = [str(i) for i in index] if named else index
    df = pd.DataFrame(data, columns=columns, index=rows)
    with atomic_path(path) as tmp:
        df.to_hdf(tmp, key="df_with_missing", mode="w")
