"""The shape prior behind the suggestions, trained in a background thread.

Training data: the manual labels (a sample counts once its view has ``min_view_clicks`` clicks)
and, with ``--run``, the run's accepted samples. Training starts when there are ``min_frames``
such frames and again whenever ``retrain_every`` more were labeled; the previous prior keeps
answering meanwhile. The prior is the project's :class:`~mbw.prior.ShapePriorFilter`.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from mbw.label.suggest import Predictor

if TYPE_CHECKING:
    from mbw.prior import ShapePriorFilter


def default_prior_config():
    """Settings for a prior trained while the user labels: the trusted samples only (there are
    no candidates yet), short training, one thread, and its restarts one after the other (it
    trains in a thread of the labeling server, which forks no processes)."""
    from mbw.prior import PriorConfig, PriorRuntimeConfig, PriorTrainingConfig

    return PriorConfig(seed=0, training=PriorTrainingConfig(candidate_weight=0.0, max_steps=600, patience=20),
                       runtime=PriorRuntimeConfig(num_threads=1, parallel_restarts=False))


def trusted_samples(W: np.ndarray, min_view_clicks: int = 3) -> np.ndarray:
    """(N, V) bool: samples of ``W`` (N, V, P, 2) with at least ``min_view_clicks`` joints."""
    return np.isfinite(W).all(-1).sum(-1) >= min_view_clicks


class PriorService:
    """Holds the current prior; :meth:`update` starts a training thread when it is worth it."""

    def __init__(self, min_frames: int = 4, retrain_every: int = 2, min_view_clicks: int = 3, config=None) -> None:
        self.min_frames = int(min_frames)
        self.retrain_every = int(retrain_every)
        self.min_view_clicks = int(min_view_clicks)
        self.config = config
        self.filter: ShapePriorFilter | None = None  # once trained
        self.trained_on = 0  # trusted frames of the prior in use
        self.state = "none"  # none | training | ready | failed
        self.message = ""
        self.seconds = 0.0
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._pending = 0

    # -- queries ---------------------------------------------------------------------------
    @property
    def threshold(self) -> float:
        return 0.05 if self.filter is None else float(self.filter.threshold)

    def predictor(self) -> Predictor | None:
        flt = self.filter
        if flt is None:
            return None

        def predict(W: np.ndarray) -> np.ndarray:
            return flt.predict(np.asarray(W, np.float32))["W_hat"]

        return predict

    def status(self) -> dict:
        return {"state": self.state, "frames": self.trained_on, "message": self.message,
                "seconds": round(self.seconds, 1), "min_frames": self.min_frames}

    # -- training --------------------------------------------------------------------------
    def training_set(
        self, W_manual: np.ndarray, W_run: np.ndarray | None = None, accepted_run: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Labels (N, V, P, 2) and trusted flags (N, V): manual samples win over the run's."""
        trusted = trusted_samples(W_manual, self.min_view_clicks)
        W = np.where(trusted[..., None, None], W_manual, np.nan)
        if W_run is not None and accepted_run is not None:
            use_run = accepted_run & ~trusted
            W = np.where(use_run[..., None, None], W_run, W)
            trusted = trusted | use_run
        return W.astype(np.float32), trusted

    def update(
        self, W_manual: np.ndarray, W_run: np.ndarray | None = None, accepted_run: np.ndarray | None = None
    ) -> bool:
        """Start training in the background when there are enough new trusted frames.
        Returns whether a training thread was started."""
        W, trusted = self.training_set(W_manual, W_run, accepted_run)
        n = int(trusted.any(1).sum())
        with self._lock:
            busy = self._thread is not None and self._thread.is_alive()
            enough = n >= self.min_frames and (self.filter is None or n >= self.trained_on + self.retrain_every)
            if busy or not enough or (self.state == "failed" and n == self._pending):
                return False
            self.state = "training" if self.filter is None else self.state
            self.message = f"training the shape prior on {n} frames"
            self._pending = n
            self._thread = threading.Thread(target=self._train, args=(W, trusted, n), daemon=True, name="mbw-prior")
            self._thread.start()
            return True

    def _train(self, W: np.ndarray, trusted: np.ndarray, n: int) -> None:
        from mbw.prior import ShapePriorFilter

        t0 = time.perf_counter()
        try:
            flt = ShapePriorFilter(self.config or default_prior_config()).fit(W, trusted)
        except Exception as exc:  # shown in the app; the previous prior stays in use
            with self._lock:
                self.state = "ready" if self.filter is not None else "failed"
                self.message = f"shape prior training failed: {type(exc).__name__}: {exc}"
            return
        with self._lock:
            self.filter, self.trained_on, self.state = flt, n, "ready"
            self.seconds = time.perf_counter() - t0
            self.message = f"shape prior trained on {n} frames in {self.seconds:.1f} s"

    def wait(self, timeout: float | None = None) -> None:
        """Wait for a running training thread (for tests and benchmarks)."""
        t = self._thread
        if t is not None:
            t.join(timeout)
