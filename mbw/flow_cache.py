"""On-disk cache of propagated tracks, keyed by the input frames, the labels and the settings.

The key is a SHA-256 over: the identity of every frame the sequence reads (path, size and
mtime of each image file, or of each video file, with the per-view offsets and the frame count;
for sequences without files, the pixels themselves), the manual labels, and the tracking
settings (backend and its parameters, RAFT weights file hash, threshold, ...). A changed image,
label or setting gives a new key; stale entries are simply never read again. Entries are
``<key>.npz`` files written atomically (:mod:`mbw.io.atomic`).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mbw.io.atomic import atomic_path
from mbw.io.frames import ArraySource
from mbw.tracking import FrameSequence, TrackResult

#: bump when the cached arrays' meaning changes
CACHE_VERSION = 1


def _file_id(path: Path) -> list[Any]:
    st = path.stat()
    return [str(path.resolve()), st.st_size, st.st_mtime_ns]


def _pixel_digest(seq: FrameSequence, view: int, n: int) -> str:
    h = hashlib.sha256()
    for i in range(n):
        f = np.ascontiguousarray(seq.frame(view, i))
        h.update(str(f.shape).encode())
        h.update(f.tobytes())
    return h.hexdigest()


def sequence_identity(seq: FrameSequence) -> Any:
    """A JSON-able description of exactly the frames ``seq`` reads (see module docstring).

    Image folders and videos are named by their files (path, size, mtime); frames held in memory
    (no sources, or an :class:`~mbw.io.frames.ArraySource`) by a hash of their pixels.
    """
    n = seq.num_frames
    sources = getattr(seq, "sources", None)
    if sources is None:
        return {"frames": n, "pixels": [_pixel_digest(seq, v, n) for v in range(seq.num_views)]}
    offsets = list(getattr(seq, "offsets", [0] * seq.num_views))
    views: list[dict[str, Any]] = []
    for v, (src, off) in enumerate(zip(sources, offsets, strict=True)):
        files = getattr(src, "files", None)
        if files is not None:
            views.append({"files": [_file_id(Path(f)) for f in files[off : off + n]]})
        elif isinstance(src, ArraySource):
            views.append({"pixels": _pixel_digest(seq, v, n)})
        else:
            views.append({"video": _file_id(Path(src.path)), "offset": off, "frames": n})
    return {"frames": n, "views": views}


def cache_key(seq: FrameSequence, W_manual: np.ndarray, manual: np.ndarray, settings: dict[str, Any]) -> str:
    """Hex SHA-256 key for one propagation call."""
    h = hashlib.sha256()
    h.update(
        json.dumps({"version": CACHE_VERSION, "settings": settings}, sort_keys=True, default=str).encode()
    )
    h.update(json.dumps(sequence_identity(seq), sort_keys=True).encode())
    W = np.ascontiguousarray(np.asarray(W_manual, np.float32))
    m = np.ascontiguousarray(np.asarray(manual, bool))
    h.update(str(W.shape).encode())
    h.update(W.tobytes())
    h.update(m.tobytes())
    return h.hexdigest()


class TrackCache:
    """One cache entry under ``cache_dir`` for one propagation call."""

    def __init__(
        self,
        cache_dir: str | os.PathLike,
        seq: FrameSequence,
        W_manual: np.ndarray,
        manual: np.ndarray,
        settings: dict[str, Any],
    ) -> None:
        self.dir = Path(cache_dir)
        self.key = cache_key(seq, W_manual, manual, settings)
        self.path = self.dir / f"tracks-{self.key[:32]}.npz"
        self.settings = settings

    def load(self) -> TrackResult | None:
        """The cached result, or None when absent or unreadable."""
        if not self.path.is_file():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as z:
                if str(z["key"]) != self.key:
                    return None
                return TrackResult(
                    W=z["W"].astype(np.float32),
                    fb_error=z["fb_error"].astype(np.float32),
                    distance=z["distance"].astype(np.float32),
                    direction=z["direction"].astype(np.int8),
                )
        except (OSError, ValueError, KeyError):
            return None

    def save(self, result: TrackResult) -> Path:
        """Write ``result`` atomically; returns the entry's path."""
        self.dir.mkdir(parents=True, exist_ok=True)
        direction = (
            result.direction if result.direction is not None else np.zeros(result.W.shape[:3], np.int8)
        )
        with atomic_path(self.path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                key=np.array(self.key),
                W=result.W,
                fb_error=result.fb_error,
                distance=result.distance,
                direction=direction,
                settings=np.array(json.dumps(self.settings, sort_keys=True, default=str)),
            )
        return self.path
