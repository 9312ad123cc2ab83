"""Frame sources: lazily read frames of one view from a folder of images or a video file.

Every source gives ``len(src)`` frames, ``src[i] -> (H, W, 3) uint8 RGB`` and
``src.size -> (width, height)``. Frames are decoded on demand and only a few recent ones are
kept in a small LRU cache, so no source ever holds a whole video in memory. Unreadable files
raise :class:`~mbw.errors.InputError` naming the file.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mbw.errors import InputError
from mbw.io.video import COUNT_SLACK, FrameIndex, VideoReader, build_index
from mbw.io.zoo import natural_key

IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png")
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".webm")

#: Frames kept per source by default.
DEFAULT_CACHE_SIZE = 8


class FrameSource(ABC):
    """One view's frames with random access and a small LRU cache of decoded frames."""

    def __init__(self, path: str | os.PathLike, cache_size: int = DEFAULT_CACHE_SIZE) -> None:
        self.path = Path(path)
        self.cache_size = max(0, int(cache_size))
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()

    @abstractmethod
    def __len__(self) -> int: ...

    @property
    @abstractmethod
    def size(self) -> tuple[int, int]:
        """(width, height) of every frame."""

    @abstractmethod
    def _read(self, index: int) -> np.ndarray:
        """Decode frame ``index`` (already bounds-checked) as (H, W, 3) uint8 RGB."""

    def __getitem__(self, index: int) -> np.ndarray:
        """Frame ``index`` as a fresh (H, W, 3) uint8 RGB array (negative indices allowed)."""
        n = len(self)
        i = int(index)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {index} out of range for {n} frames of {self.path}")
        frame = self._cache.get(i)
        if frame is not None:
            self._cache.move_to_end(i)
            return frame.copy()
        frame = self._read(i)
        if self.cache_size:
            self._cache[i] = frame
            while len(self._cache) > self.cache_size:
                self._cache.popitem(last=False)
            return frame.copy()
        return frame

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, frames={len(self)})"


class ArraySource(FrameSource):
    """Frames already in memory (a list of (H, W, 3) uint8 RGB arrays of one size): for tests,
    notebooks and frames produced by another program. Nothing is copied or cached."""

    def __init__(self, frames: Sequence[np.ndarray], name: str = "<memory>") -> None:
        super().__init__(name, cache_size=0)
        self.frames = list(frames)
        if not self.frames:
            raise ValueError("an ArraySource needs at least one frame")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def size(self) -> tuple[int, int]:
        h, w = self.frames[0].shape[:2]
        return w, h

    def _read(self, index: int) -> np.ndarray:
        return self.frames[index]


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read one image file as (H, W, 3) uint8 RGB; InputError naming the file if unreadable."""
    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise InputError(path, "image not found") from None
    except OSError as exc:
        raise InputError(path, f"cannot read image ({exc.strerror})") from None
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise InputError(path, "unreadable image (empty, truncated or not a JPEG/PNG)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class ImageFolderSource(FrameSource):
    """Frames from ``*.jpg|*.jpeg|*.png`` files of one folder, in natural sort order."""

    def __init__(self, folder: str | os.PathLike, cache_size: int = DEFAULT_CACHE_SIZE) -> None:
        super().__init__(folder, cache_size)
        if not self.path.exists():
            raise InputError(self.path, "view folder not found")
        if not self.path.is_dir():
            raise InputError(self.path, "expected a folder of images, got a file")
        self.files: list[Path] = sorted(
            (p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()),
            key=lambda p: natural_key(p.name),
        )
        if not self.files:
            raise InputError(self.path, "empty view: no .jpg/.jpeg/.png images in this folder")
        self._size: tuple[int, int] | None = None

    def __len__(self) -> int:
        return len(self.files)

    @property
    def size(self) -> tuple[int, int]:
        if self._size is None:
            first = self[0]
            self._size = (first.shape[1], first.shape[0])
        return self._size

    def _read(self, index: int) -> np.ndarray:
        path = self.files[index]
        img = read_image(path)
        wh = (img.shape[1], img.shape[0])
        if self._size is None:
            first = img if index == 0 else read_image(self.files[0])
            self._size = (first.shape[1], first.shape[0])
        if wh != self._size:
            raise InputError(
                path,
                f"image is {wh[0]}x{wh[1]} but the view's first image is {self._size[0]}x{self._size[1]}",
            )
        return img


class VideoSource(FrameSource):
    """Frames of a video file, frame-exact by presentation timestamp (PyAV, :mod:`mbw.io.video`).

    The file is indexed once (every frame's pts and the keyframes) when the source is opened;
    frame ``i`` is the ``i``-th frame in presentation order, also in variable-frame-rate files.
    Sequential reads decode the next frame; other reads seek to the keyframe before the frame.
    The decoder is opened lazily and reopened in a new process (so a source can go to
    DataLoader workers; the index travels with it).
    """

    def __init__(self, path: str | os.PathLike, cache_size: int = DEFAULT_CACHE_SIZE) -> None:
        super().__init__(path, cache_size)
        if not self.path.exists():
            raise InputError(self.path, "video not found")
        if not self.path.is_file():
            raise InputError(self.path, "expected a video file, got a folder")
        index = build_index(self.path)
        n = len(index)
        if n <= 0:
            raise InputError(self.path, "empty view: the video has no frames")
        if index.header_frames and n < index.header_frames - COUNT_SLACK:
            raise InputError(self.path, f"truncated or corrupt video: the header says {index.header_frames} "
                             f"frames but only {n} can be decoded")
        self._reader = VideoReader(self.path, index)
        #: mean frame rate; per-frame times are in :attr:`times` (variable frame rate)
        self.fps: float = index.fps
        first = self._read(0)  # fails early on a video that cannot be decoded at all
        self._size = (first.shape[1], first.shape[0])
        self._check_end()
        if self.cache_size:
            self._cache[0] = first

    @property
    def index(self) -> FrameIndex:
        return self._reader.index

    @property
    def times(self) -> np.ndarray:
        """(N,) float64 presentation time of each frame, seconds."""
        return self._reader.index.times

    def _check_end(self) -> None:
        """Decode the last frame now, so a truncated video fails before any heavy work."""
        n = len(self)
        if n <= 1:
            return
        try:
            self._read(n - 1)
        except InputError:
            head = self.index.header_frames or n
            raise InputError(self.path, f"truncated or corrupt video: the header says {head} frames "
                             f"but frame {n - 1} cannot be decoded") from None

    def __len__(self) -> int:
        return len(self._reader)

    @property
    def size(self) -> tuple[int, int]:
        return self._size

    def _read(self, index: int) -> np.ndarray:
        return self._reader.frame(index)

    def close(self) -> None:
        """Close the decoder (it is reopened on the next read)."""
        self._reader.close()

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.update(_cache=OrderedDict())
        return state


def open_source(path: str | os.PathLike, cache_size: int = DEFAULT_CACHE_SIZE) -> FrameSource:
    """A folder of images -> :class:`ImageFolderSource`; a video file -> :class:`VideoSource`."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "view folder or video not found")
    if path.is_dir():
        return ImageFolderSource(path, cache_size)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        return VideoSource(path, cache_size)
    raise InputError(
        path, f"not a folder of images or a video ({', '.join(VIDEO_SUFFIXES)}): unknown file type"
    )


#: The mean absolute grey difference (0-255) above which a stored image of a labeled frame is not
#: the video frame it is mapped to (re-encoding and decoders differ by a grey level or two).
FRAME_MATCH_TOLERANCE = 6.0


def _grey(rgb: np.ndarray) -> np.ndarray:
    return rgb.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)


def check_frames_match(images: Sequence[tuple[str | os.PathLike, int]], video: str | os.PathLike,
                       tolerance: float = FRAME_MATCH_TOLERANCE) -> None:
    """Check that each ``(image file, frame)`` shows frame ``frame`` of ``video`` (a video or frame
    folder): InputError naming the first image that does not (file, frame, mean grey difference),
    so that labels made on those images never land on other images."""
    if not images:
        return
    src = open_source(video, cache_size=0)
    for image, i in sorted(images, key=lambda p: p[1]):
        if not 0 <= i < len(src):
            raise InputError(image, f"labeled frame {i} is beyond the end of {video} ({len(src)} frames)")
        a, b = _grey(read_image(image)), _grey(src[i])
        if a.shape != b.shape:
            raise InputError(image, f"is {a.shape[1]}x{a.shape[0]} pixels but frame {i} of {video} is "
                             f"{b.shape[1]}x{b.shape[0]}: the labels belong to another video")
        diff = float(np.mean(np.abs(a - b)))
        if diff > tolerance:
            raise InputError(image, f"does not show frame {i} of {video} (mean grey difference {diff:.1f}, more "
                             f"than {tolerance:g}): the labels belong to another video")
