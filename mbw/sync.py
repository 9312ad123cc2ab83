"""Synchronizing views that were started by hand: frame offsets (and drift) between recordings.

Convention (the ``sync.json`` file of ``mbw sync``)::

    {"reference": "CAM_1", "offsets": {"CAM_2": d, ...}, "rate": {"CAM_2": r, ...},
     "confidence": {"CAM_2": c, ...}, "method": {"CAM_2": "audio" | "motion", ...}}

Frame ``i`` of a view shows the same instant as frame ``i * r + d`` of the reference view
(``r`` = 1 without drift), so ``d > 0`` means the view started ``d`` frames after the reference.
:func:`sequence_offsets` turns ``d`` into the non-negative per-view frame offsets of
:class:`~mbw.sequence.MultiViewSequence` (frames skipped at the start of each view).

Estimators (pure functions of 1-D signals):

* :func:`audio_lag`: cross-correlation of two audio tracks' onset envelopes (a clap, voices)
  by FFT, to the sample; drift from the lags of windows along the tracks (:func:`audio_drift`).
* :func:`signal_lag`: normalized cross-correlation over integer lags of per-frame signals
  (image motion energy, :func:`motion_energy`), for views without audio.

The confidence is the peak's normalized correlation times its margin over the best lag away
from it (0: no evidence, 1: an unambiguous perfect match).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.jsonfile import read_json


@dataclass
class SyncResult:
    """Offsets of each view against the reference (the first view); see module docstring."""

    reference: str
    offsets: dict[str, int]
    rate: dict[str, float] = field(default_factory=dict)
    confidence: dict[str, float] = field(default_factory=dict)
    method: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"reference": self.reference, "offsets": dict(self.offsets), "rate": dict(self.rate),
                "confidence": dict(self.confidence), "method": dict(self.method)}

    def table(self) -> str:
        lines = ["| view | offset (frames) | rate | confidence | from |", "|---|---|---|---|---|",
                 f"| {self.reference} | 0 | 1 | reference | |"]
        for name, d in self.offsets.items():
            lines.append(f"| {name} | {d:+d} | {self.rate.get(name, 1.0):.6f} | "
                         f"{self.confidence.get(name, float('nan')):.2f} | {self.method.get(name, '')} |")
        return "\n".join(lines)


# -- estimators ----------------------------------------------------------------------------------


def _xcorr(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Full cross-correlation c[k] = sum_t a[t + k] b[t] for k = -(len(b)-1) .. len(a)-1, by FFT."""
    n = len(a) + len(b) - 1
    size = 1 << (n - 1).bit_length()
    fa, fb = np.fft.rfft(a, size), np.fft.rfft(b, size)
    c = np.fft.irfft(fa * np.conj(fb), size)
    return np.concatenate([c[-(len(b) - 1):] if len(b) > 1 else c[:0], c[: len(a)]])


def _confidence(c: np.ndarray, k: int, norm: float, exclusion: int) -> float:
    """Peak correlation (normalized by ``norm``) times its margin over the best lag outside
    ``exclusion`` samples around the peak."""
    if norm <= 0 or not np.isfinite(norm):
        return 0.0
    peak = float(c[k]) / norm
    away = np.abs(np.arange(len(c)) - k) > exclusion
    second = float(c[away].max()) / norm if away.any() else 0.0
    return float(np.clip(peak, 0, 1) * np.clip((peak - max(second, 0.0)) / max(peak, 1e-12), 0, 1))


def onset_envelope(x: np.ndarray, rate: int, smooth_s: float = 0.002) -> np.ndarray:
    """(M,) float64: the positive changes of a track's smoothed magnitude, so claps and other
    sharp onsets dominate and microphone gain and hum do not."""
    x = np.asarray(x, np.float64)
    k = max(1, int(round(smooth_s * rate)))
    env = np.convolve(np.abs(x - x.mean()), np.ones(k) / k, mode="same")
    onset = np.maximum(np.diff(env, prepend=env[:1]), 0.0)
    return onset - onset.mean()


def audio_lag(a: np.ndarray, b: np.ndarray, rate: int, max_lag_s: float | None = None) -> tuple[float, float]:
    """Seconds by which events in track ``b`` come later than in track ``a`` (negative: earlier),
    and a confidence in [0, 1]. Both tracks are mono float samples at ``rate`` Hz."""
    ea, eb = onset_envelope(a, rate), onset_envelope(b, rate)
    c = _xcorr(eb, ea)  # c[k]: eb[t + k] ~ ea[t], k = lag of b after a
    lags = np.arange(-(len(ea) - 1), len(eb))
    if max_lag_s is not None:
        c = np.where(np.abs(lags) <= max_lag_s * rate, c, -np.inf)
    k = int(np.argmax(c))
    norm = float(np.sqrt((ea ** 2).sum() * (eb ** 2).sum()))
    return float(lags[k]) / rate, _confidence(np.where(np.isfinite(c), c, 0.0), k, norm, int(0.05 * rate))


def audio_drift(a: np.ndarray, b: np.ndarray, rate: int, lag_s: float, windows: int = 6,
                min_confidence: float = 0.3) -> float:
    """The clock-rate ratio of ``b`` to ``a`` from the lags of ``windows`` windows along ``a``
    (each searched within 0.1 s of ``lag_s``): 1 when fewer than 3 windows hold a clear event."""
    win = len(a) // windows
    if win < rate // 2:
        return 1.0
    t, lags = [], []
    for w in range(windows):
        s = w * win
        seg = a[s:s + win]
        lo = max(0, s + int((lag_s - 0.1) * rate))
        hi = min(len(b), s + win + int((lag_s + 0.1) * rate))
        if hi - lo < win // 2:
            continue
        lag, conf = audio_lag(seg, b[lo:hi], rate)
        if conf >= min_confidence:
            t.append((s + win / 2) / rate)
            lags.append(lag + lo / rate - s / rate)
    if len(t) < 3:
        return 1.0
    slope = float(np.polyfit(t, lags, 1)[0])  # lag grows by `slope` seconds per second of a
    return 1.0 / (1.0 + slope)


def signal_lag(a: np.ndarray, b: np.ndarray, max_lag: int, min_overlap: int = 8) -> tuple[int, float]:
    """The integer lag ``k`` (|k| <= max_lag) that best matches ``b[t] ~ a[t + k]`` by normalized
    (Pearson) correlation over the overlap, and a confidence in [0, 1].

    For per-frame signals of two views: ``k`` is the offset ``d`` of the module docstring (frame
    ``t`` of ``b``'s view is frame ``t + k`` of ``a``'s)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    scores: dict[int, float] = {}
    for k in range(-max_lag, max_lag + 1):
        lo, hi = max(0, -k), min(len(b), len(a) - k)
        if hi - lo < min_overlap:
            continue
        x, y = a[lo + k:hi + k], b[lo:hi]
        x, y = x - x.mean(), y - y.mean()
        den = float(np.sqrt((x * x).sum() * (y * y).sum()))
        scores[k] = float((x * y).sum() / den) if den > 0 else 0.0
    if not scores:
        return 0, 0.0
    best_k = max(scores, key=lambda k: scores[k])
    peak = scores[best_k]
    others = [s for k, s in scores.items() if abs(k - best_k) > 2]
    second = max(others) if others else 0.0
    conf = float(np.clip(peak, 0, 1) * np.clip((peak - max(second, 0.0)) / max(peak, 1e-12), 0, 1))
    return int(best_k), conf


def motion_energy(frames, size: int = 64) -> np.ndarray:
    """(N,) float64: the mean absolute change of each frame from the previous one (grey, longest
    side ``size`` px), from an iterable of (H, W, 3) uint8 frames; the first entry repeats the second."""
    import cv2

    out: list[float] = []
    prev = None
    for img in frames:
        h, w = img.shape[:2]
        s = size / max(h, w)
        g = cv2.resize(cv2.cvtColor(np.asarray(img, np.uint8), cv2.COLOR_RGB2GRAY),
                       (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA).astype(np.float32)
        out.append(0.0 if prev is None else float(np.abs(g - prev).mean()))
        prev = g
    e = np.asarray(out)
    if len(e) > 1:
        e[0] = e[1]
    return e


# -- the sync file -------------------------------------------------------------------------------


def save_sync(result: SyncResult, path: str | os.PathLike) -> None:
    from mbw.io.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(result.to_dict(), indent=1) + "\n")


def load_sync(path: str | os.PathLike) -> SyncResult:
    """Read a ``sync.json``; InputError naming the file when it is not one."""
    path = Path(path)
    doc = read_json(path, "sync JSON", missing="sync file not found")
    if not isinstance(doc, dict) or not isinstance(doc.get("offsets"), dict):
        raise InputError(path, "not a sync file: needs an 'offsets' object {view: frames}")
    try:
        offsets = {str(k): int(v) for k, v in doc["offsets"].items()}
        if any(float(v) != int(v) for v in doc["offsets"].values()):
            raise ValueError("offsets must be whole frames")
        rate = {str(k): float(v) for k, v in (doc.get("rate") or {}).items()}
        conf = {str(k): float(v) for k, v in (doc.get("confidence") or {}).items()}
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"invalid sync file ({exc})") from None
    return SyncResult(reference=str(doc.get("reference", "")), offsets=offsets, rate=rate, confidence=conf,
                      method={str(k): str(v) for k, v in (doc.get("method") or {}).items()})


def sequence_offsets(sync: SyncResult, view_names: Sequence[str], path: str | os.PathLike | None = None) -> list[int]:
    """Per-view frames to skip (non-negative) so that aligned frame ``t`` is the same instant in
    every view: ``offset[v] = base - d[v]`` with the reference's ``d = 0`` and ``base`` the largest ``d``."""
    d = []
    for name in view_names:
        if name == sync.reference or (not sync.reference and name == view_names[0]):
            d.append(0)
        elif name in sync.offsets:
            d.append(int(sync.offsets[name]))
        else:
            raise InputError(path, f"the sync file has no offset for view {name} (it has {sorted(sync.offsets)})")
    base = max(0, max(d))
    return [base - x for x in d]


def shift_labels(W: np.ndarray, offsets: Sequence[int], num_frames: int) -> np.ndarray:
    """Labels in each view's own frame numbers ``W`` (N, V, P, 2) -> aligned frames
    (num_frames, V, P, 2): aligned frame ``t`` of view ``v`` is its frame ``t + offsets[v]``."""
    W = np.asarray(W, np.float32)
    out = np.full((num_frames, *W.shape[1:]), np.nan, np.float32)
    for v, o in enumerate(offsets):
        src = W[int(o):int(o) + num_frames, v]
        out[:len(src), v] = src
    return out
