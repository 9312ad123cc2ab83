"""Atomic file writes: write to a temporary name in the same folder, then rename; and the rule
that nothing is written into an input folder (:func:`check_outside`).

The temporary file gets the mode the file would have had from a plain ``open(path, "w")``: that
of the file it replaces, or ``0o666`` less the user's umask for a new one (``mkstemp`` alone
would leave every output readable by its owner only).
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from mbw.errors import InputError


def check_outside(path: str | os.PathLike, folder: str | os.PathLike, what: str = "the output folder") -> None:
    """InputError naming ``path`` when it is the input ``folder`` or inside it: mbw never writes
    into its input. Call it before any work."""
    p, f = Path(path).resolve(), Path(folder).resolve()
    if p == f or f in p.parents:
        raise InputError(path, f"{what} must not be inside the input folder {folder}")


def default_mode(directory: bool = False) -> int:
    """The mode a new file (or folder) gets from a plain ``open``/``mkdir``: 0o666 (0o777) less
    the user's umask. ``mkstemp``/``mkdtemp`` use 0o600/0o700 instead; outputs made through
    them are given this mode."""
    mask = os.umask(0)
    os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


def _temporary_beside(path: Path, suffix: str) -> Path:
    """A new empty file ``.NAME.<random><suffix>.tmp`` beside ``path``, with ``path``'s future mode."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
    try:
        try:
            mode = stat.S_IMODE(os.stat(path).st_mode)
        except FileNotFoundError:
            mode = default_mode()
        os.fchmod(fd, mode)
    finally:
        os.close(fd)
    return Path(tmp)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was, so a
    reader never sees a half-written file; an ``OSError`` with an errno but no file name (a
    full disk) gets ``path`` as its ``filename``. ``suffix`` defaults to the target's suffix (some
    writers, e.g. ``np.savez``, look at it).
    """
    path = Path(path)
    tmp_path = _temporary_beside(path, path.suffix if suffix is None else suffix)
    tmp = os.fspath(tmp_path)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename in (None, tmp):  # ENOSPC
            exc.filename = os.fspath(path)
        raise


@contextlib.contextmanager
def atomic_paths(paths: Sequence[str | os.PathLike]) -> Iterator[list[Path]]:
    """Several files written together: yield one temporary path beside each target; only when
    the block succeeds are all of them flushed to disk and then renamed onto their targets.

    On any exception every temporary file is removed and every target is left as it was (a
    full disk while writing the third file keeps the previous first and second too). An
    ``OSError`` with an errno but no file name gets the target (or the targets' folder) as its
    ``filename``.
    """
    targets = [Path(p) for p in paths]
    tmps: list[Path] = []
    try:
        for path in targets:
            tmps.append(_temporary_beside(path, path.suffix))
        yield list(tmps)
        for tmp_path in tmps:
            with open(tmp_path, "rb+") as f:
                os.fsync(f.fileno())
        for tmp_path, path in zip(tmps, targets, strict=True):
            os.replace(tmp_path, path)
    except BaseException as exc:
        for tmp_path in tmps:
            with contextlib.suppress(FileNotFoundError):
                tmp_path.unlink()
        if (
            isinstance(exc, OSError)
            and exc.errno is not None
            and targets
            and (exc.filename is None or Path(exc.filename) in tmps)
        ):
            folders = {p.parent for p in targets}
            exc.filename = os.fspath(targets[0] if len(targets) == 1 or len(folders) > 1 else targets[0].parent)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))
