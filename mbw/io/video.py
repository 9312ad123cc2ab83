"""Frame-exact video through PyAV (FFmpeg): an index of presentation timestamps, seeking, writing.

A video's frame ``i`` is the ``i``-th frame in presentation order. :func:`build_index` demuxes
the file once (no decoding) and records every frame's presentation timestamp (pts) and which
frames are keyframes; :class:`VideoReader` then decodes frame ``i`` by its pts: it decodes
forward from the current position when no keyframe lies between, and otherwise seeks to the
keyframe at or before the frame and decodes from there. Frame numbers therefore never depend on
a frame rate, which is what makes variable-frame-rate phone video exact (OpenCV's
``CAP_PROP_POS_FRAMES`` converts the index to a time with the average rate and lands on the wrong
frame there).

Also :func:`write_video` (H.264 ``yuv420p`` mp4 that browsers play, optional explicit per-frame
times and a mono audio track) and :func:`read_audio` (an audio track as mono float samples).
Problems with a file raise :class:`~mbw.errors.InputError` naming it.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from mbw.errors import InputError

#: A video whose header over-counts its decodable frames by at most this many is accepted.
COUNT_SLACK = 2


@dataclass(frozen=True)
class FrameIndex:
    """Where each frame of a video is: ``pts`` (N,) int64 ascending presentation timestamps in
    units of ``time_base`` seconds, ``keyframe`` (N,) bool, ``seek_ts`` (N,) int64 the timestamp
    to hand the demuxer to land on each frame's keyframe, and ``header_frames`` (the count the
    container claims, 0 when it does not say).

    ``seek_ts`` is not simply ``pts``: mp4 demuxers compare a seek target with decode timestamps
    shifted by the first frame's reordering delay, so with B-frames at a variable frame rate a
    seek to a keyframe's pts can land one keyframe early (correct, but a whole group of frames
    slower). The larger of pts and dts + that shift lands on the keyframe itself.
    """

    pts: np.ndarray
    keyframe: np.ndarray
    time_base: Fraction
    header_frames: int = 0
    seek_ts: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.pts)

    @property
    def times(self) -> np.ndarray:
        """(N,) float64 presentation time of each frame in seconds, from the file's start."""
        return self.pts.astype(np.float64) * float(self.time_base)

    @functools.cached_property
    def key_before(self) -> np.ndarray:
        """(N,) int64: the last keyframe at or before each frame (0 when none is marked)."""
        idx = np.where(self.keyframe, np.arange(len(self.pts)), 0)
        return np.maximum.accumulate(idx) if len(idx) else idx

    @functools.cached_property
    def position(self) -> dict[int, int]:
        """pts -> frame index."""
        return {int(p): i for i, p in enumerate(self.pts)}

    @property
    def fps(self) -> float:
        """Mean frame rate (frames per second) over the file; 0 for a single frame."""
        t = self.times
        return float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 and t[-1] > t[0] else 0.0


def _open(path: Path) -> av.container.InputContainer:
    try:
        return av.open(str(path), mode="r")
    except FileNotFoundError:
        raise InputError(path, "video not found") from None
    except (av.FFmpegError, OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(path, f"unreadable video ({_reason(exc)})") from None


def _reason(exc: BaseException) -> str:
    text = " ".join(str(getattr(exc, "strerror", None) or exc).split())
    return text or type(exc).__name__


def _video_stream(path: Path, container: av.container.InputContainer):
    if not container.streams.video:
        raise InputError(path, "the file has no video stream")
    return container.streams.video[0]


def _index_from_packets(path: Path) -> FrameIndex | None:
    """Demux only: one entry per packet. None when some packet lacks a timestamp."""
    container = _open(path)
    try:
        stream = _video_stream(path, container)
        pts: list[int] = []
        dts: list[int] = []
        key: list[bool] = []
        for packet in container.demux(stream):
            if packet.size == 0 or packet.is_discard or packet.is_corrupt:
                continue
            if packet.pts is None:
                return None
            pts.append(int(packet.pts))
            dts.append(int(packet.dts) if packet.dts is not None else int(packet.pts))
            key.append(bool(packet.is_keyframe))
        return _make_index(pts, key, stream, dts)
    except av.FFmpegError:
        return None  # a damaged container: count what can be decoded instead
    finally:
        container.close()


def _index_from_decoding(path: Path) -> FrameIndex:
    """Decode every frame (slow, exact): for files whose packets carry no usable timestamps."""
    container = _open(path)
    try:
        stream = _video_stream(path, container)
        pts: list[int] = []
        key: list[bool] = []
        n = 0
        try:
            for frame in container.decode(stream):
                t = frame.pts
                pts.append(int(t) if t is not None else (pts[-1] + 1 if pts else 0))
                key.append(bool(frame.key_frame) or n == 0)
                n += 1
        except av.FFmpegError:
            pass  # a damaged tail: keep the frames before it (the caller compares counts)
        return _make_index(pts, key, stream)
    finally:
        container.close()


def _make_index(pts: list[int], key: list[bool], stream, dts: list[int] | None = None) -> FrameIndex:
    p = np.asarray(pts, np.int64)
    k = np.asarray(key, bool)
    d = p.copy() if dts is None else np.asarray(dts, np.int64)
    shift = int(p[0] - d[0]) if len(p) else 0  # the first frame's reordering delay
    seek = np.maximum(p, d + max(shift, 0))
    order = np.argsort(p, kind="stable")
    p, k, seek = p[order], k[order], seek[order]
    if len(p) > 1:  # duplicated timestamps: keep the first
        keep = np.concatenate([[True], np.diff(p) > 0])
        p, k, seek = p[keep], k[keep], seek[keep]
    if len(k):
        k[0] = True
    tb = stream.time_base or Fraction(1, 1)
    return FrameIndex(pts=p, keyframe=k, time_base=Fraction(tb), header_frames=int(stream.frames or 0),
                      seek_ts=seek)


def build_index(path: str | os.PathLike) -> FrameIndex:
    """The :class:`FrameIndex` of a video, by demuxing (decoding only when packets lack pts).

    Cached per process by (path, size, modification time), so a file is indexed once.
    """
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(path, "video not found") from None
    return _cached_index(str(path.resolve()), st.st_size, st.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _cached_index(path: str, size: int, mtime_ns: int) -> FrameIndex:
    index = _index_from_packets(Path(path))
    if index is None:
        index = _index_from_decoding(Path(path))
    return index


class VideoReader:
    """Random access to the frames of one video by presentation timestamp.

    ``reader[i]`` is frame ``i`` as (H, W, 3) uint8 RGB. The container is opened lazily and
    reopened in a new process, so a reader can go to DataLoader workers (the index travels with it).
    """

    def __init__(self, path: str | os.PathLike, index: FrameIndex | None = None) -> None:
        self.path = Path(path)
        self.index = build_index(self.path) if index is None else index
        self._container: av.container.InputContainer | None = None
        self._stream: av.VideoStream | None = None
        self._frames: Iterator[av.VideoFrame] | None = None
        self._pid: int | None = None
        self._pos: int | None = None  # index of the frame the decoder returned last
        self.seeks = 0  # seeks so far (for tests and benchmarks)
        self.decoded = 0  # frames decoded so far, those skipped on the way to a target included

    def __len__(self) -> int:
        return len(self.index)

    def _ensure_open(self) -> tuple[av.container.InputContainer, av.VideoStream]:
        if self._container is None or self._stream is None or self._pid != os.getpid():
            self._container = _open(self.path)
            self._stream = _video_stream(self.path, self._container)
            self._frames, self._pid, self._pos = None, os.getpid(), None
        return self._container, self._stream

    def _seek(self, i: int) -> None:
        """Position the decoder before frame ``i``: at the keyframe at or before it."""
        container, stream = self._ensure_open()
        k = int(self.index.key_before[i])
        self.seeks += 1
        ts = self.index.pts if self.index.seek_ts is None else self.index.seek_ts
        self._seek_to(container, stream, int(ts[k]), i)
        self._frames = container.decode(stream)
        self._pos = None

    def _seek_to(self, container, stream, ts: int, i: int) -> None:
        """``container.seek`` to ``ts``; a demuxer that refuses (a damaged or foreign file) is the
        file's problem, named as such."""
        try:
            container.seek(ts, stream=stream, backward=True, any_frame=False)
        except av.FFmpegError as exc:
            self._frames, self._pos = None, None
            raise InputError(self.path, f"cannot seek to frame {i} ({_reason(exc)}): not a readable video") from None

    def _next_frame(self):
        try:
            f = next(self._frames)
        except (StopIteration, av.FFmpegError):
            return None
        self.decoded += 1
        return f

    def frame(self, i: int, to_array: bool = True):
        """Decode frame ``i`` (0 <= i < len): an RGB array, or the ``av.VideoFrame`` itself."""
        n = len(self.index)
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range for {n} frames of {self.path}")
        self._ensure_open()
        pos = self._pos
        forward = self._frames is not None and pos is not None and pos < i and (
            int(self.index.key_before[i]) <= pos or i - pos <= 1)
        for attempt in range(2):
            if not forward:
                if attempt == 0:
                    self._seek(i)
                else:  # the seek landed past the frame: start from the beginning
                    container, stream = self._ensure_open()
                    self.seeks += 1
                    self._seek_to(container, stream, 0, i)
                    self._frames, self._pos = container.decode(stream), None
            target = int(self.index.pts[i])
            while True:
                f = self._next_frame()
                if f is None:
                    self._frames, self._pos = None, None
                    raise InputError(self.path, f"cannot decode frame {i} of {n} (truncated or corrupt video)")
                t = f.pts
                if t is None:
                    continue
                j = self.index.position.get(int(t))
                if j is not None:
                    self._pos = j
                if int(t) < target:
                    continue
                if int(t) == target:
                    return f.to_ndarray(format="rgb24") if to_array else f
                break  # overshot: the decoder started after the frame
            forward = False
        self._frames, self._pos = None, None
        raise InputError(self.path, f"cannot reach frame {i} of {n} by seeking (corrupt video index?)")

    __getitem__ = frame

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container = self._stream = self._frames = None
        self._pos = None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.update(_container=None, _stream=None, _frames=None, _pid=None, _pos=None)
        return state

    def __del__(self) -> None:
        c = self.__dict__.get("_container")
        if c is not None:
            try:
                c.close()
            except Exception:  # noqa: BLE001 - interpreter shutdown
                pass


def read_audio(path: str | os.PathLike, rate: int = 8000) -> tuple[np.ndarray, float] | None:
    """The first audio track as mono float32 samples at ``rate`` Hz and the container time (s) of
    its first sample; None when the file has no audio."""
    path = Path(path)
    container = _open(path)
    try:
        if not container.streams.audio:
            return None
        stream = container.streams.audio[0]
        resampler = av.AudioResampler(format="flt", layout="mono", rate=rate)
        chunks: list[np.ndarray] = []
        start: float | None = None
        try:
            for frame in container.decode(stream):
                if start is None and frame.pts is not None:
                    start = float(frame.pts * (frame.time_base or Fraction(1, rate)))
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1))
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().reshape(-1))
        except av.FFmpegError as exc:
            raise InputError(path, f"cannot decode the audio track ({_reason(exc)})") from None
        if not chunks:
            return None
        return np.concatenate(chunks).astype(np.float32), float(start or 0.0)
    finally:
        container.close()


def write_video(
    path: str | os.PathLike,
    frames: Iterable[np.ndarray],
    fps: float = 30.0,
    times: np.ndarray | None = None,
    audio: np.ndarray | None = None,
    audio_rate: int = 8000,
    gop: int = 12,
    crf: int = 18,
    codec: str = "libx264",
) -> Path:
    """Encode RGB uint8 frames (H, W, 3) as an H.264 ``yuv420p`` mp4 at ``path`` (not atomic:
    callers write to a temporary name). ``times`` (N,) seconds gives each frame its own
    presentation time (variable frame rate); ``audio`` (M,) float mono samples in [-1, 1] at
    ``audio_rate`` adds an AAC track starting at time 0. Odd widths or heights are padded by one
    pixel (yuv420p needs even sizes). Returns ``path``.
    """
    path = Path(path)
    tb = Fraction(1, 90_000)
    container = av.open(str(path), mode="w", format="mp4")
    try:
        stream = container.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
        assert isinstance(stream, av.VideoStream)
        stream.pix_fmt = "yuv420p"
        stream.codec_context.time_base = tb
        stream.codec_context.gop_size = gop
        if codec == "libx264":
            stream.options = {"crf": str(crf), "preset": "veryfast"}
        astream = None
        if audio is not None:
            astream = container.add_stream("aac", rate=audio_rate)
            assert isinstance(astream, av.AudioStream)
            astream.layout = "mono"
        count = 0
        for img in frames:
            img = np.ascontiguousarray(np.asarray(img, np.uint8))
            if img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(f"frame {count} must be (H, W, 3) uint8 RGB, got {img.shape}")
            h, w = img.shape[:2]
            if h % 2 or w % 2:
                img = np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            if count == 0:
                stream.width, stream.height = img.shape[1], img.shape[0]
                size = img.shape[:2]
            elif img.shape[:2] != size:
                raise ValueError(f"frame {count} is {w}x{h}, expected {size[1]}x{size[0]}")
            f = av.VideoFrame.from_ndarray(img, format="rgb24")
            t = count / fps if times is None else float(times[count])
            f.pts, f.time_base = int(round(t / tb)), tb
            for packet in stream.encode(f):
                container.mux(packet)
            count += 1
        if count == 0:
            raise ValueError("no frames to write")
        for packet in stream.encode():
            container.mux(packet)
        if astream is not None:
            _encode_audio(container, astream, np.asarray(audio, np.float32), audio_rate)
    finally:
        container.close()
    return path


def _encode_audio(container, stream, samples: np.ndarray, rate: int) -> None:
    chunk = 1024
    for start in range(0, len(samples), chunk):
        block = samples[start:start + chunk]
        frame = av.AudioFrame.from_ndarray(block.reshape(1, -1), format="flt", layout="mono")
        frame.sample_rate = rate
        frame.pts = start
        frame.time_base = Fraction(1, rate)
        for packet in stream.encode(frame):
            container.mux(packet)
    for packet in stream.encode():
        container.mux(packet)
