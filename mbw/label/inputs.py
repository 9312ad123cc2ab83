"""Checks of a recording before ``mbw label`` serves it: every view opens, the views have the
same frame count (or a ``sync.json`` aligns them, as ``mbw fit --data.sync`` does), and every
image file is a complete JPEG or PNG (its signature and end marker are read, which finds empty,
truncated and foreign files without decoding them all; the first and last frame of each view are
decoded). Each problem is an InputError naming the file."""

from __future__ import annotations

import os
from pathlib import Path

from mbw.errors import InputError
from mbw.io.frames import ImageFolderSource

_JPEG_START, _JPEG_END = b"\xff\xd8\xff", b"\xff\xd9"
_PNG_START, _PNG_END = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


def check_image_file(path: Path) -> None:
    """InputError unless ``path`` starts and ends like a complete JPEG or PNG."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(8)
            fh.seek(max(0, size - 64))
            tail = fh.read()
    except OSError as exc:
        raise InputError(path, f"cannot read image ({exc.strerror})") from None
    if size == 0:
        raise InputError(path, "unreadable image (empty file)")
    if head.startswith(_JPEG_START):
        if _JPEG_END not in tail.rstrip(b"\x00\r\n "):
            raise InputError(path, "unreadable image (truncated JPEG: no end marker)")
    elif head.startswith(_PNG_START):
        if not tail.endswith(_PNG_END):
            raise InputError(path, "unreadable image (truncated PNG: no IEND chunk)")
    else:
        raise InputError(path, "unreadable image (not a JPEG or PNG)")


def open_recording(root: str | os.PathLike, sync: str | os.PathLike | None = None):
    """The :class:`~mbw.sequence.MultiViewSequence` of ``ROOT/images``, fully checked; with
    ``sync`` (a ``sync.json``) its views aligned by the offsets and rates in it."""
    from mbw.sequence import MultiViewSequence

    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "folder not found")
    images = root / "images"
    if not images.is_dir():
        raise InputError(images, "no images folder: expected ROOT/images/CAM_1/ (frames) or ROOT/images/CAM_1.mp4")
    raw = MultiViewSequence.from_folder(images, offsets=[0] * _count_views(images))  # any lengths
    lengths = [len(s) for s in raw.sources]
    if sync is not None:
        from mbw.sync import frame_indices, load_sync

        index = frame_indices(load_sync(sync), raw.view_names, lengths, sync)
        seq = MultiViewSequence(raw.sources, raw.view_names, frame_index=index)
    elif len(set(lengths)) > 1:
        odd = next(k for k, n in enumerate(lengths) if n != lengths[0])
        counts = ", ".join(f"{nm}: {n}" for nm, n in zip(raw.view_names, lengths, strict=True))
        raise InputError(raw.sources[odd].path, f"views have different frame counts ({counts}): give their offsets "
                         f"with --sync sync.json (mbw sync {root} --out sync.json writes it), or trim the views "
                         "to start at the same instant and to the same length")
    else:
        seq = raw
    for v, src in enumerate(seq.sources):
        if isinstance(src, ImageFolderSource):
            for f in src.files:
                check_image_file(f)
        seq.frame(v, 0)
        seq.frame(v, seq.num_frames - 1)
    return seq


def _count_views(images: Path) -> int:
    from mbw.io.zoo import is_view_name

    return max(1, sum(1 for p in {p.name if p.is_dir() else p.stem for p in images.iterdir()} if is_view_name(p)))
