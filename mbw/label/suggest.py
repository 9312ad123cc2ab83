"""Multi-view help while labeling one frame: proposals for the joints not clicked yet, and flags
on clicks the other views contradict.

Everything here is pure geometry around a *predictor*: a function mapping clicks ``W``
(B, V, P, 2) (NaN = not clicked) to the shape prior's reprojection ``W_hat`` (B, V, P, 2) in
every view (:meth:`mbw.prior.ShapePriorFilter.predict`'s ``W_hat``; NaN in views without joints).

* A view's weak-perspective camera is only known once it has ``min_view_clicks`` clicks of its
  own; the prior proposes there, from the 3D shape that *all* views' clicks give. Views with
  fewer clicks are left out of the prior's input and get the ``fallback`` instead (with a run:
  its detector's keypoints on that frame, or the run's stored labels when it has no detector).
* A click is checked against its leave-one-out prediction: the same frame with that one click
  removed. A residual above ``threshold`` (fraction of the view's box diagonal) flags it; when
  swapping it with its left/right twin brings both twins within the threshold, the flag says so.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

#: clicks (B, V, P, 2) -> reprojection (B, V, P, 2)
Predictor = Callable[[np.ndarray], np.ndarray]


@dataclass
class Flag:
    """A click the other views contradict."""

    view: int
    joint: int
    error: float  # residual as a fraction of the view's box diagonal
    swap: int | None = None  # the left/right twin it was probably confused with

    def message(self, names: Sequence[str]) -> str:
        if self.swap is not None:
            return f"{names[self.joint]} and {names[self.swap]} look swapped (left/right mix-up?)"
        return f"{names[self.joint]} disagrees with the other views ({100 * self.error:.0f}% of the box)"


@dataclass
class Proposal:
    """Proposals of one frame: ``W`` (V, P, 2) where a joint is not clicked (NaN elsewhere),
    ``source`` per view ('prior', 'detector', 'run' or None) and the :class:`Flag` list."""

    W: np.ndarray
    source: list[str | None]
    flags: list[Flag] = field(default_factory=list)


def clicked(W: np.ndarray) -> np.ndarray:
    """(V, P) bool: the joint is clicked (both coordinates finite)."""
    return np.isfinite(W).all(-1)


def known_views(W: np.ndarray, min_view_clicks: int = 3) -> np.ndarray:
    """(V,) bool: the view has enough clicks for its camera to be solved."""
    return clicked(W).sum(-1) >= min_view_clicks


def prior_input(W: np.ndarray, min_view_clicks: int = 3) -> np.ndarray:
    """The clicks of ``W`` (V, P, 2) with the views whose camera is unknown blanked (NaN)."""
    out = np.array(W, np.float32, copy=True)
    out[~known_views(W, min_view_clicks)] = np.nan
    return out


def propose(
    predict: Predictor | None,
    W: np.ndarray,
    min_view_clicks: int = 3,
    fallback: np.ndarray | None = None,
    fallback_source: str = "run",
) -> Proposal:
    """Proposals for the joints of ``W`` (V, P, 2) not clicked yet.

    Views with a known camera get the prior's reprojection (``predict`` may be None: no prior);
    the others get ``fallback`` (V, P, 2) where given, with ``fallback_source`` as their source
    (``"detector"``: the run's detector on this frame; ``"run"``: the run's stored labels).
    """
    W = np.asarray(W, np.float32)
    V, P, _ = W.shape
    out = np.full((V, P, 2), np.nan, np.float32)
    source: list[str | None] = [None] * V
    known = known_views(W, min_view_clicks)
    if predict is not None and known.any():
        hat = np.asarray(predict(prior_input(W, min_view_clicks)[None]), np.float32)[0]
        out[known] = hat[known]
        for k in np.flatnonzero(known):
            source[int(k)] = "prior"
    if fallback is not None:
        fb = np.asarray(fallback, np.float32)
        for v in range(V):
            if source[v] is None and np.isfinite(fb[v]).all(-1).any():
                out[v] = fb[v]
                source[v] = fallback_source
    out[clicked(W)] = np.nan
    return Proposal(W=out, source=source)


def leave_one_out(W: np.ndarray, min_view_clicks: int = 3) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """One copy of the prior's input per checkable click, with that click removed: (B, V, P, 2)
    and the (view, joint) removed in each. A click is checkable when its view keeps a known
    camera without it and some other view is known (the contradiction must come from it)."""
    base = prior_input(W, min_view_clicks)
    c = clicked(base)
    counts = c.sum(-1)
    known = counts >= min_view_clicks
    batch, which = [], []
    for v, j in zip(*np.nonzero(c), strict=True):
        if counts[v] - 1 < min_view_clicks or known.sum() < 2:
            continue
        x = base.copy()
        x[v, j] = np.nan
        batch.append(x)
        which.append((int(v), int(j)))
    V, P, _ = np.shape(W)
    return (np.stack(batch) if batch else np.zeros((0, V, P, 2), np.float32)), which


def check_clicks(
    predict: Predictor,
    W: np.ndarray,
    threshold: float,
    pairs: Sequence[tuple[int, int]] = (),
    min_view_clicks: int = 3,
) -> list[Flag]:
    """Clicks of ``W`` (V, P, 2) whose leave-one-out residual exceeds ``threshold``."""
    W = np.asarray(W, np.float32)
    batch, which = leave_one_out(W, min_view_clicks)
    if not which:
        return []
    hat = np.asarray(predict(batch), np.float32)  # (B, V, P, 2)
    loo = {(v, j): float(np.linalg.norm(W[v, j] - hat[b, v, j]) / max(1e-6, _diag(hat[b, v])))
           for b, (v, j) in enumerate(which)}
    twin = {a: b for a, b in pairs} | {b: a for a, b in pairs}
    flags = []
    for (v, j), err in loo.items():
        if not np.isfinite(err) or err <= threshold:
            continue
        flag = Flag(view=v, joint=j, error=err)
        k = twin.get(j)
        if k is not None and (v, k) in loo:
            b = which.index((v, j))
            swapped = np.linalg.norm(W[v, j] - hat[b, v, k]) / max(1e-6, _diag(hat[b, v]))
            if swapped <= threshold:
                flag.swap = k
        flags.append(flag)
    return flags


def _diag(points: np.ndarray) -> float:
    """Box diagonal of the finite rows of ``points`` (P, 2)."""
    p = points[np.isfinite(points).all(-1)]
    return float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) else 0.0
