"""Atomic file writes: write to a temporary name in the same folder, then rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was, so a
    reader never sees a half-written file; an ``OSError`` with an errno but no file name (a
    full disk) gets ``path`` as its ``filename``. ``suffix`` defaults to the target's suffix (some
    writers, e.g. ``np.savez``, look at it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=(path.suffix if suffix is None else suffix) + ".tmp",
        dir=path.parent,
    )
    os.close(fd)
    tmp_path = Path(tmp)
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
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix + ".tmp", dir=path.parent)
            os.close(fd)
            tmps.append(Path(tmp))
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
        named = isinstance(exc, OSError) and exc.errno is not None
        if named and targets and (exc.filename is None or Path(exc.filename) in tmps):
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
