"""Corruption regimes for 2D keypoint candidates, reusable by every benchmark.

``corrupt(W, regime, fraction, rng)`` takes clean 2D (N, V, P, 2) (NaN where missing), adds
1-2 px jitter to every present joint and corrupts ``fraction`` of the present samples:

* ``gross`` (as trackers fail), one of, chosen uniformly per corrupted sample:
  a left/right swap (a listed pair, else two random joints), one or two joints jumped to the
  background by 6-40% of the box diagonal, or 3-5 joints drifting together by 6-30%;
* ``subtle`` (as detectors err): one or two joints off by 5-15% of the box diagonal;
* ``none``: jitter only.

A sample is an outlier when its worst joint is off the clean position by more than
``outlier_fraction`` (default 5%) of its clean box diagonal (so a swap of two nearby joints
can be an inlier).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mbw.boxes import box_diagonal

__all__ = ["Corruption", "box_diagonal", "corrupt"]


@dataclass
class Corruption:
    """Corrupted candidates and what was done to them."""

    W: np.ndarray  # (N, V, P, 2) corrupted candidates
    corrupted: np.ndarray  # (N, V) bool: a corruption was applied
    outlier: np.ndarray  # (N, V) bool: worst joint off by more than outlier_fraction
    error: np.ndarray  # (N, V, P) joint error as a fraction of the clean box diagonal


def _direction(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(a), np.sin(a)])


def corrupt(
    W: np.ndarray,
    regime: str = "gross",
    fraction: float = 0.3,
    rng: np.random.Generator | None = None,
    pairs: Sequence[tuple[int, int]] = (),
    jitter_px: tuple[float, float] = (1.0, 2.0),
    outlier_fraction: float = 0.05,
    protect: np.ndarray | None = None,
    jitter_protected: bool = True,
) -> Corruption:
    """Corrupt ``fraction`` of the present samples of ``W`` (N, V, P, 2) (see module doc).

    ``protect`` (N, V) bool marks samples that are never corrupted, e.g. the trusted labels
    (they still get the jitter, as clicked labels do, unless ``jitter_protected`` is False).
    """
    if regime not in ("gross", "subtle", "none"):
        raise ValueError(f"unknown regime {regime!r}")
    rng = rng or np.random.default_rng(0)
    W = np.asarray(W, np.float64)
    N, V, P, _ = W.shape
    ok = np.isfinite(W).all(-1)  # (N, V, P)
    present = ok.any(-1)
    protect = np.zeros((N, V), bool) if protect is None else np.asarray(protect, bool)
    diag = box_diagonal(W)  # (N, V)
    out = W.copy()
    sigma = rng.uniform(*jitter_px, size=(N, V, 1, 1)) / np.sqrt(2)
    out = out + rng.normal(size=W.shape) * sigma
    if not jitter_protected:
        out[protect] = W[protect]
    corrupted = np.zeros((N, V), bool)
    if regime != "none":
        cand = np.argwhere(present & ~protect & (ok.sum(-1) >= 3))
        k = int(round(fraction * len(cand)))
        for n, v in cand[rng.permutation(len(cand))[:k]]:
            joints = np.flatnonzero(ok[n, v])
            d = diag[n, v]
            if regime == "subtle":
                for j in rng.choice(joints, size=min(len(joints), rng.integers(1, 3)), replace=False):
                    out[n, v, j] += _direction(rng) * rng.uniform(0.05, 0.15) * d
            else:
                kind = rng.integers(3)
                if kind == 0:
                    valid = [(a, b) for a, b in pairs if ok[n, v, a] and ok[n, v, b]]
                    a, b = valid[rng.integers(len(valid))] if valid else rng.choice(joints, 2, replace=False)
                    out[n, v, [a, b]] = out[n, v, [b, a]]
                elif kind == 1:
                    for j in rng.choice(joints, size=min(len(joints), rng.integers(1, 3)), replace=False):
                        out[n, v, j] += _direction(rng) * rng.uniform(0.06, 0.40) * d
                else:
                    m = min(len(joints), int(rng.integers(3, 6)))
                    start = int(rng.integers(len(joints)))
                    sel = joints[(start + np.arange(m)) % len(joints)]
                    out[n, v, sel] += _direction(rng) * rng.uniform(0.06, 0.30) * d
            corrupted[n, v] = True
    with np.errstate(invalid="ignore"):
        error = np.linalg.norm(out - W, axis=-1) / diag[..., None]
    error = np.where(ok, error, np.nan)
    worst = np.where(ok, error, -np.inf).max(-1)
    outlier = present & (worst > outlier_fraction)
    return Corruption(
        W=out.astype(np.float32), corrupted=corrupted, outlier=outlier, error=error.astype(np.float32)
    )
