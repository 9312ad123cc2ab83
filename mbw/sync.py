"""Synchronizing views that were started by hand: frame offsets (and drift) between recordings.

Convention (the ``sync.json`` file of ``mbw sync``)::

    {"reference": "CAM_1", "offsets": {"CAM_2": d, ...}, "rate": {"CAM_2": r, ...},
     "confidence": {"CAM_2": c, ...}, "method": {"CAM_2": "audio" | "motion", ...}}

Frame ``i`` of a view shows the same instant as frame ``i * r + d`` of the reference view
(``r`` = 1 without drift), so ``d > 0`` means the view started ``d`` frames after the reference.
:func:`sequence_offsets` turns ``d`` into the non-negative per-view frame offsets of
:class:`~mbw.sequence.MultiViewSequence` (frames skipped at the start of each view), and
:func:`frame_indices` ``d`` and ``r`` into its per-view frame index (drift applied).

Estimators (pure functions of arrays):

* :func:`audio_lag`: cross-correlation of two audio tracks' onset envelopes (a clap, voices)
  by FFT, to the sample; drift from the lags of windows along the tracks (:func:`audio_drift`).
* :func:`signal_lag`: normalized cross-correlation over integer lags of per-frame signals
  (image motion energy, :func:`motion_energy`), for views without audio.
* :func:`track_lag`: 2D keypoint tracks of two views, paired frame by frame at each lag, and
  the lag at which each pair is best explained as one 3D shape seen by two weak-perspective
  cameras (rank-3 Tomasi-Kanade residual, :func:`shape_residuals`); needs no shared event.

For audio and motion the confidence is the peak's normalized correlation times its margin over
the best lag away from it; for tracks the margin of the second-best valley of the residual
over the best (:func:`valley_confidence`). 0: no evidence, 1: an unambiguous match.

No answer is better than a wrong one: :func:`check_result` refuses (InputError, nothing to write)
an offset whose confidence is below :data:`CONFIDENCE_FLOOR`, and, for tracks, one whose best
lag is hardly better than a typical lag (:func:`lag_contrast` below :data:`MIN_CONTRAST`: an
animal that moves too little, or not at all, looks the same at every offset, and the valleys of
its residual are noise however deep they look), saying what would give an answer.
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

#: below these confidences an offset is not written (:func:`check_result`). Tracks: on synthetic
#: scenes without gross track errors right offsets came with 0.07 and up, a wrong one with 0.04
#: (docs/benchmarks.md, "Sync from 2D tracks").
CONFIDENCE_FLOOR = {"audio": 0.2, "motion": 0.2, "tracks": 0.05}
#: below these an offset is written but flagged for a check by eye
LOW_CONFIDENCE = {"audio": 0.2, "motion": 0.2, "tracks": 0.1}
#: tracks: the best lag's cost must lie at least this fraction below the median cost over the
#: lags tried (:func:`lag_contrast`), else the motion cannot tell offsets apart
MIN_CONTRAST = 0.35


@dataclass
class SyncResult:
    """Offsets of each view against the reference (the first view); see module docstring."""

    reference: str
    offsets: dict[str, int]
    rate: dict[str, float] = field(default_factory=dict)
    confidence: dict[str, float] = field(default_factory=dict)
    method: dict[str, str] = field(default_factory=dict)
    contrast: dict[str, float] = field(default_factory=dict)  # tracks: :func:`lag_contrast` (not saved)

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


def shape_residuals(W: np.ndarray, min_joints: int = 5, outlier: float | None = 4.0,
                    groups: np.ndarray | None = None, rounds: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per frame of ``W`` (T, V, P, 2) pixels (NaN where missing): how far its views are from
    showing ONE 3D shape through weak-perspective cameras.

    Returns ``residual`` (T,), the squared error of the rank-3 Tomasi-Kanade factorisation of the
    frame's views (:func:`mbw.geometry.factorize_views`), and ``energy`` (T,), the squared spread
    of the same coordinates about each view's centroid (its scale); both over the joints seen in
    at least two views, NaN where fewer than ``min_joints`` such joints remain (fewer than 5
    leave the rank-3 fit no freedom to fail). With ``outlier``, a joint whose residual exceeds
    ``outlier`` times the upper quartile of the joint residuals of its group of frames
    (``groups`` (T,) int, e.g. one group per lag tried; default one group) is taken for a wrong
    track, left out, and the frame fitted again (``rounds`` times), keeping ``min_joints`` joints."""
    import torch

    from mbw.geometry import factorize_views

    W = np.asarray(W, np.float64)
    min_joints = max(5, min_joints)
    present = np.isfinite(W).all(-1)  # (T, V, P)
    usable = present & (present.sum(1, keepdims=True) >= 2)  # (T, V, P)
    ok = usable.any(1).sum(-1) >= min_joints  # (T,)
    residual = np.full(len(W), np.nan)
    energy = np.full(len(W), np.nan)
    if not ok.any():
        return residual, energy
    Wo, mo = W[ok], usable[ok]

    def fit(mask: np.ndarray) -> np.ndarray:  # (T', V, P) -> (T', V, P) squared residual per joint
        complete = (mask == mask.any(1, keepdims=True)).all()
        if not complete:  # some joints missing in some views: alternating least squares
            _, _, _, W_hat = factorize_views(torch.as_tensor(np.where(mask[..., None], Wo, np.nan)), rank=3)
            d = np.where(mask[..., None], Wo - np.nan_to_num(W_hat.numpy()), 0.0)
            return (d ** 2).sum(-1)
        # every used joint in every view: the rank-3 fit of the centred 2V x P matrix is its SVD,
        # and the residual lies along the left singular vectors beyond the third (Gram matrix)
        n = np.maximum(mask.sum(-1, keepdims=True), 1)[..., None]  # (T', V, 1, 1)
        Wz = np.where(mask[..., None], Wo, 0.0)
        X = np.where(mask[..., None], Wz - Wz.sum(2, keepdims=True) / n, 0.0)  # (T', V, P, 2)
        X = X.transpose(0, 1, 3, 2).reshape(len(X), -1, X.shape[2])  # (T', 2V, P)
        _, U = np.linalg.eigh(X @ X.transpose(0, 2, 1))  # ascending: rows beyond rank 3 come first
        Ur = U[..., : max(0, X.shape[1] - 3)]  # (T', 2V, 2V-3)
        R = Ur @ (Ur.transpose(0, 2, 1) @ X)  # (T', 2V, P) the part no rank-3 fit explains
        return (R.reshape(len(X), -1, 2, X.shape[2]) ** 2).sum(2)  # (T', V, P)

    err = fit(mo)
    factor = 0.0 if outlier is None else float(outlier) ** 2
    for _ in range(rounds if outlier is not None else 0):
        col = err.sum(1)  # (T', P) per joint, over views
        used = mo.any(1)
        g = np.zeros(len(col), int) if groups is None else np.asarray(groups)[ok]
        thr = np.zeros(len(col))
        for u in np.unique(g):
            thr[g == u] = factor * np.quantile(col[g == u][used[g == u]], 0.75)
        bad = used & (col > thr[:, None])
        room = used.sum(1) - min_joints  # (T',)
        order = np.argsort(np.argsort(np.where(bad, -col, np.inf), axis=1), axis=1)  # 0 = worst
        bad &= order < room[:, None]
        if not bad.any():
            break
        mo = mo & ~bad[:, None, :]
        err = fit(mo)
    n = np.maximum(mo.sum(-1, keepdims=True), 1)[..., None]  # (T', V, 1, 1)
    Wz = np.where(mo[..., None], Wo, 0.0)
    centred = np.where(mo[..., None], Wz - Wz.sum(2, keepdims=True) / n, 0.0)
    residual[ok] = np.where(mo, err, 0.0).sum((1, 2))
    energy[ok] = (centred ** 2).sum((1, 2, 3))
    return residual, energy


def usable_frames(W: np.ndarray, min_joints: int = 5) -> np.ndarray:
    """(N,) bool: frames of one view's tracks ``W`` (N, P, 2) with at least ``min_joints`` joints."""
    return np.isfinite(np.asarray(W, np.float64)).all(-1).sum(-1) >= max(5, min_joints)


def pair_counts(ref: np.ndarray, other: np.ndarray, max_lag: int, min_joints: int = 5) -> dict[int, int]:
    """For each lag ``k`` (|k| <= max_lag): how many frames ``i`` of ``other`` and ``i + k`` of
    ``ref`` (tracks (N, P, 2)) both have ``min_joints`` joints (an upper bound on the frames
    :func:`track_lag` can compare; cheap, to refuse hopeless input before any work)."""
    a, b = usable_frames(ref, min_joints), usable_frames(other, min_joints)
    out = {}
    for k in range(-max_lag, max_lag + 1):
        lo, hi = max(0, -k), min(len(b), len(a) - k)
        out[k] = int((a[lo + k:hi + k] & b[lo:hi]).sum()) if hi > lo else 0
    return out


@dataclass
class LagCurve:
    """:func:`track_lag`'s answer: the lag, its confidence, and the cost at every lag tried."""

    lag: int
    confidence: float
    lags: np.ndarray  # (L,) int lags tried (with enough paired frames)
    cost: np.ndarray  # (L,) float residual fraction at each lag
    frames: np.ndarray  # (L,) int paired frames compared at each lag


def valley_confidence(lags: np.ndarray, cost: np.ndarray) -> tuple[int, float]:
    """The lag of the lowest ``cost`` and a confidence in [0, 1]: how much higher the
    second-best valley lies, as a fraction of the best valley's depth below the median cost.

    The best valley spans the lags around the minimum until the cost first rises above half way
    to the median; the second-best valley is the lowest local minimum outside it (or, without
    one, the lowest cost outside it). 0: another lag explains the data as well; 1: no other
    lag comes close."""
    lags, cost = np.asarray(lags), np.asarray(cost, np.float64)
    b = int(np.argmin(cost))
    med = float(np.median(cost))
    depth = med - float(cost[b])
    if len(cost) < 3 or depth <= 0:
        return int(lags[b]), 0.0
    half = cost[b] + depth / 2
    lo = b
    while lo > 0 and cost[lo - 1] <= half:
        lo -= 1
    hi = b
    while hi < len(cost) - 1 and cost[hi + 1] <= half:
        hi += 1
    outside = np.ones(len(cost), bool)
    outside[lo:hi + 1] = False
    if not outside.any():
        return int(lags[b]), 1.0
    left = np.concatenate([[np.inf], cost[:-1]])
    right = np.concatenate([cost[1:], [np.inf]])
    minima = outside & (cost <= left) & (cost <= right)
    second = float(cost[minima].min() if minima.any() else cost[outside].min())
    return int(lags[b]), float(np.clip((second - cost[b]) / depth, 0.0, 1.0))


def lag_costs(ref: np.ndarray, other: np.ndarray, lags, min_frames: int = 20, min_joints: int = 5,
              trim: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cost of each of ``lags`` (see :func:`track_lag`) for tracks ``ref`` (N0, P, 2) and
    ``other`` (N1, P, 2): (lags tried (L,), cost (L,), paired frames (L,)), leaving out lags
    with fewer than ``min_frames`` paired frames."""
    ref, other = np.asarray(ref, np.float64), np.asarray(other, np.float64)
    a, b = usable_frames(ref, min_joints), usable_frames(other, min_joints)
    tried, idx = [], []
    for k in lags:
        i = np.flatnonzero(b)
        i = i[(i + k >= 0) & (i + k < len(a))]
        i = i[a[i + k]]
        if len(i) >= min_frames:
            tried.append(int(k))
            idx.append(i)
    if not tried:
        return np.zeros(0, int), np.zeros(0), np.zeros(0, int)
    i_all = np.concatenate(idx)
    j_all = np.concatenate([i + k for i, k in zip(idx, tried, strict=True)])
    groups = np.concatenate([np.full(len(i), n) for n, i in enumerate(idx)])
    res, en = shape_residuals(np.stack([other[i_all], ref[j_all]], 1), min_joints, groups=groups)
    cost, frames = [], []
    for n in range(len(tried)):
        r, e = res[groups == n], en[groups == n]
        keep = np.isfinite(r) & (e > 0)
        r, e = r[keep], e[keep]
        if trim > 0 and len(r) > 1:
            order = np.argsort(r / e)[: max(1, int(np.ceil(len(r) * (1 - trim))))]
            r, e = r[order], e[order]
        cost.append(float(r.sum() / e.sum()) if len(r) else np.inf)
        frames.append(len(r))
    c, f = np.asarray(cost), np.asarray(frames)
    ok = np.isfinite(c) & (f >= min_frames)
    return np.asarray(tried)[ok], c[ok], f[ok]


def lag_contrast(cost: np.ndarray) -> float:
    """How much lower the best lag's cost is than the median over the lags tried, as a fraction
    of the median: near 0 when every lag explains the tracks about as well (an animal that does
    not move, or moves rigidly), near 1 when only the best lag does."""
    cost = np.asarray(cost, np.float64)
    med = float(np.median(cost)) if len(cost) else 0.0
    return float(np.clip(1.0 - cost.min() / med, 0.0, 1.0)) if med > 0 and np.isfinite(med) else 0.0


def check_result(res: SyncResult, path: str | os.PathLike | None = None) -> None:
    """Refuse (InputError naming ``path``, one line saying what to do) a result with an offset that
    cannot be trusted: a confidence below :data:`CONFIDENCE_FLOOR`, or tracks whose best lag is
    hardly better than any other (:data:`MIN_CONTRAST`)."""
    for name, d in res.offsets.items():
        method = res.method.get(name, "")
        conf = res.confidence.get(name, float("nan"))
        floor = CONFIDENCE_FLOOR.get(method, 0.2)
        contrast = res.contrast.get(name, 1.0) if method == "tracks" else 1.0
        if conf >= floor and contrast >= MIN_CONTRAST:
            continue
        why = (f"confidence {conf:.2f} is below {floor:g}" if not conf >= floor else
               f"the best offset fits only {100 * contrast:.0f}% better than a typical one (needs "
               f"{100 * MIN_CONTRAST:.0f}%): the animal moves too little to tell offsets apart")
        root = os.fspath(path) if path is not None else "ROOT"
        advice = {
            "audio": "record a clap that every camera hears, or sync from 2D tracks (label a few frames with "
                     "mbw label, mbw track, then mbw sync --tracks)",
            "motion": f"label a few frames (mbw label {root}), propagate them (mbw track --input {root} --output "
                      f"TRACKS), then mbw sync {root} --tracks TRACKS; or record a clap that every camera hears",
            "tracks": "give tracks of a stretch where the animal moves its body (walks, turns, moves its limbs), "
                      "or record a clap that every camera hears",
        }.get(method, "")
        raise InputError(path, f"cannot tell the offset of {name} from {method or 'the data'} (best guess {d:+d} "
                         f"frames, but {why}); nothing written. To sync: {advice}")


def is_trusted(res: SyncResult) -> bool:
    """Whether :func:`check_result` accepts ``res``."""
    try:
        check_result(res)
    except InputError:
        return False
    return True


def track_lag(ref: np.ndarray, other: np.ndarray, max_lag: int, min_frames: int = 20,
              min_joints: int = 5, trim: float = 0.1) -> LagCurve:
    """The lag ``k`` (|k| <= max_lag) for which frame ``i`` of ``other`` and frame ``i + k`` of
    ``ref`` are best explained as ONE 3D shape per frame seen by two weak-perspective cameras.

    ``ref`` (N0, P, 2) and ``other`` (N1, P, 2) are 2D tracks of the same joints in each view's
    own frames (pixels, NaN where missing). For each lag the paired frames are factorised at
    rank 3 (:func:`shape_residuals`); the cost is the summed residual over the summed spread of
    the paired frames (the worst ``trim`` fraction of frames by their own residual fraction
    left out, so a few wrong tracks do not decide). At a wrong lag the two views show different
    poses, which no single shape explains; rigid motion between the instants does not count, so
    it is the animal's articulation that decides, and a repeating gait shows as further valleys
    one stride apart (the confidence, :func:`valley_confidence`, says how clearly the best wins).
    Lags with fewer than ``min_frames`` paired frames are not tried; ``k`` is the offset ``d``
    of the module docstring."""
    L, c, f = lag_costs(ref, other, range(-max_lag, max_lag + 1), min_frames, min_joints, trim)
    if not len(L):
        return LagCurve(0, 0.0, L, c, f)
    lag, conf = valley_confidence(L, c)
    return LagCurve(lag, conf, L, c, f)


def track_offsets(views: Sequence[np.ndarray], max_lag: int, min_frames: int = 20, min_joints: int = 5,
                  radius: int = 2) -> tuple[list[int], list[LagCurve]]:
    """Offsets ``d`` of views 1.. against view 0 from their tracks (each (N_v, P, 2)).

    Each view is first matched to view 0 alone (:func:`track_lag`). With three or more views the
    offsets are then chosen together within ``radius`` frames of those: the combination with the
    least summed cost over every pair of views (view ``l`` against view ``k`` at lag
    ``d_l - d_k``), so the pairs without the reference vote too. Returns the offsets and each
    view's curve against view 0 (its confidence)."""
    curves = [track_lag(views[0], v, max_lag, min_frames, min_joints) for v in views[1:]]
    d0 = [c.lag for c in curves]
    if len(views) < 3 or not all(len(c.lags) for c in curves):
        return d0, curves
    import itertools

    def table(lags: np.ndarray, cost: np.ndarray) -> dict[int, float]:
        return {int(k): float(x) for k, x in zip(lags, cost, strict=True)}

    pair = {(0, k + 1): table(c.lags, c.cost) for k, c in enumerate(curves)}
    for k, m in itertools.combinations(range(1, len(views)), 2):
        centre = d0[m - 1] - d0[k - 1]
        L, c, _ = lag_costs(views[k], views[m], range(centre - 2 * radius, centre + 2 * radius + 1),
                            min_frames, min_joints)
        if len(L):
            pair[(k, m)] = table(L, c)
    best, best_cost = d0, np.inf
    for combo in itertools.product(*(range(d - radius, d + radius + 1) for d in d0)):
        d = (0, *combo)
        total = sum(t.get(d[m] - d[k], np.inf) for (k, m), t in pair.items())
        if total < best_cost:
            best, best_cost = list(combo), total
    return [int(x) for x in best], curves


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
        if any(not (np.isfinite(r) and r > 0) for r in rate.values()):
            raise ValueError("rates must be positive numbers")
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


def frame_indices(sync: SyncResult, view_names: Sequence[str], lengths: Sequence[int],
                  path: str | os.PathLike | None = None) -> list[np.ndarray]:
    """Per view (N,) int: the source frame shown as aligned frame ``t``, drift included.

    The aligned frames follow the reference's clock: aligned frame ``t`` is the reference's frame
    ``j = t + base`` (``base`` the largest offset ``d``, as in :func:`sequence_offsets`), and
    view ``k``'s frame ``round((j - d_k) / r_k)``, the one that shows that instant (frame ``i``
    of view ``k`` shows the instant of reference frame ``r_k * i + d_k``). ``N`` is the number
    of aligned frames every view (``lengths[v]`` frames) has. With every rate 1 this is
    ``t + sequence_offsets(...)[v]``."""
    offs = sequence_offsets(sync, view_names, path)
    ref = view_names.index(sync.reference) if sync.reference in view_names else 0
    base = offs[ref]
    j = np.arange(base, max(base, int(lengths[ref])))  # the reference's frames
    index, n = [], None
    for v, name in enumerate(view_names):
        r = 1.0 if v == ref else float(sync.rate.get(name, 1.0))
        if not (np.isfinite(r) and r > 0):
            raise InputError(path, f"rate of view {name} must be a positive number, got {r}")
        d = base - offs[v]
        ix = np.floor((j - d) / r + 0.5).astype(np.int64)
        count = int(np.searchsorted(ix, int(lengths[v])))  # ix is non-decreasing
        index.append(ix)
        n = count if n is None else min(n, count)
    if not n or n <= 0:
        counts = ", ".join(f"{name}: {c}" for name, c in zip(view_names, lengths, strict=True))
        raise InputError(path, f"after these offsets no frame is seen by every view (frames {counts})")
    return [ix[:n] for ix in index]


def align_labels(W: np.ndarray, frame_index: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Labels in each view's own frame numbers ``W`` (N, V, P, 2) -> aligned frames
    (T, V, P, 2), where aligned frame ``t`` of view ``v`` is its frame ``frame_index[v][t]``;
    and (V,) int: each view's labeled frames inside its aligned span that no aligned frame shows
    (a faster or drifting clock skips them; labels before or after the span are simply out)."""
    W = np.asarray(W, np.float32)
    T = len(frame_index[0])
    out = np.full((T, *W.shape[1:]), np.nan, np.float32)
    skipped = np.zeros(W.shape[1], np.int64)
    for v, ix in enumerate(frame_index):
        ix = np.asarray(ix, np.int64)
        inside = ix < len(W)
        out[inside, v] = W[ix[inside], v]
        labeled = np.flatnonzero(np.isfinite(W[:, v]).all(-1).any(-1))
        span = labeled[(labeled >= ix[0]) & (labeled <= ix[-1])]
        skipped[v] = int((~np.isin(span, ix)).sum())
    return out, skipped


def warn_skipped(skipped: np.ndarray, view_names: Sequence[str], source: str | os.PathLike) -> None:
    """One line on stderr per view whose labeled frames the aligned frames skip (:func:`align_labels`)."""
    import sys

    for name, k in zip(view_names, np.asarray(skipped), strict=True):
        if k:
            print(f"mbw: warning: {source}: {int(k)} labeled frame(s) of {name} fall between the aligned frames "
                  "(its clock runs faster than the reference's) and are not used", file=sys.stderr)
