"""The run's detector (``RUN/detector.ckpt``) as the proposer for views whose camera is not known
yet (fewer than 3 clicks of their own), run live on the frame being labeled.

The checkpoint is loaded once, through :func:`mbw.models.detector.load_detector` (restricted
unpickling; a checkpoint of another skeleton is refused before the server starts). A frame's
views are detected once, on its first display (:meth:`DetectorProposals.prefetch` when the page
asks for the frame, in one background thread), and kept: later proposals for that frame cost a
dictionary look-up. Crops follow the run's box of each sample (``RUN/labels`` ``BBox``); a view
without one is cropped as the whole image. Frames are read under the app's frame lock, because a
video decoder must not be used by two threads at once.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np


class LockedFrames:
    """``seq`` (a :class:`~mbw.sequence.MultiViewSequence`) whose :meth:`frame` holds ``lock``."""

    def __init__(self, seq, lock: threading.Lock) -> None:
        self._seq, self._lock = seq, lock

    def frame(self, view: int, index: int) -> np.ndarray:
        with self._lock:
            return self._seq.frame(view, index)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._seq, name)


class DetectorProposals:
    """Keypoints (V, P, 2) of every view of a frame from a trained detector, computed once per frame.

    ``box`` (N, V, 4) x0, y0, x1, y1 is the crop of each sample (NaN: the whole image).
    """

    def __init__(self, model, seq, box: np.ndarray | None = None, lock: threading.Lock | None = None) -> None:
        self.model = model
        self.seq = LockedFrames(seq, lock or threading.Lock())
        n, v = seq.num_frames, seq.num_views
        self.box = np.full((n, v, 4), np.nan, np.float32) if box is None else np.asarray(box, np.float32)
        if self.box.shape != (n, v, 4):
            raise ValueError(f"box must be ({n}, {v}, 4), got {self.box.shape}")
        self.path: Path | None = None
        self.seconds: dict[int, float] = {}  # frame -> detector wall time, s
        self._cache: dict[int, Future] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mbw-detector")

    @classmethod
    def from_run(cls, run_dir: Path, seq, skeleton, box: np.ndarray | None = None,
                 lock: threading.Lock | None = None) -> DetectorProposals | None:
        """The detector of ``run_dir``, or None when the run has no ``detector.ckpt``. Raises
        InputError (naming the file) for a checkpoint that is unreadable, unsafe or of another
        skeleton."""
        from mbw.models.detector import load_detector
        from mbw.run_dir import RunDir

        path = RunDir(run_dir).detector
        if not path.exists():
            return None
        out = cls(load_detector(path, skeleton=skeleton, map_location="cpu"), seq, box, lock)
        out.path = path
        return out

    def prefetch(self, frame: int) -> Future:
        """Start detecting ``frame`` (once; later calls return the same future)."""
        with self._lock:
            fut = self._cache.get(frame)
            if fut is None:
                fut = self._cache[frame] = self._pool.submit(self._detect, frame)
            return fut

    def get(self, frame: int, timeout: float | None = 60.0) -> np.ndarray:
        """(V, P, 2) float32 full-image pixels of ``frame`` (NaN where not detected)."""
        return self.prefetch(frame).result(timeout)

    def _detect(self, frame: int) -> np.ndarray:
        from mbw.inference import predict_keypoints

        t0 = time.perf_counter()
        V = self.seq.num_views
        samples = np.stack([np.full(V, frame), np.arange(V)], 1)  # (V, 2) frame, view
        W, _ = predict_keypoints(self.model, self.seq, samples, self.box, batch_size=V, progress=False)
        self.seconds[frame] = time.perf_counter() - t0
        return W[frame]

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
