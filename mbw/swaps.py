"""Left/right swaps in one view, found by the other views and fixed before selection (pure numpy).

A detector (or a flow track through crossing legs) often gives a limb's left and right joints
each other's place in one view, while another view has them right. No camera is needed to see
it: under affine cameras the views' centred 2D joints of one frame, stacked into a (2V, P)
matrix, have rank 3, so a chain exchanged in one view leaves a residual beyond the third
singular value (:func:`affine_residual`, in box diagonals: the RMS distance of the joints to the
nearest rank-3 fit).

:func:`correct_swaps` tests, in turn, every exchange group (all the left/right pairs at once, a
mirrored view; each limb chain, i.e. pairs joined by bones; each pair alone) in every view. A
state per frame says which view's group is exchanged (or none); a frame's cost is its affine
residual under that state, an exchange is allowed only where it brings the residual below
``ratio`` times the residual as labeled (and ``min_gain`` under it), and a Viterbi pass over
time adds the motion of the joints between consecutive frames in every view. With two views the
residual cannot say which view is wrong (exchanging in either gives the same matrix up to a
permutation of its columns); the motion can: the wrong view's joints jump where its swap
begins and ends, unless the two joints meet there (legs crossing), where the exchange costs
nothing. Manual labels are never exchanged, and they anchor the pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mbw.boxes import box_diagonal
from mbw.nanstats import nanmean, nanmedian

__all__ = ["AffineViews", "SwapConfig", "SwapResult", "affine_residual", "correct_swaps", "exchange_groups",
           "fit_affine_views", "limb_chains", "view_columns"]


@dataclass
class SwapConfig:
    """Settings of :func:`correct_swaps` (distances in box diagonals).

    Args:
        enabled: run the swap correction in the loop (before the prior is fitted and selects).
        ratio: a group is looked at only where, in some frame, an exchange brings the mean
            residual of its joints below this share of their residual as labeled...
        min_gain: ...and lower it by at least this much.
        exchange_cost: the cost of a frame exchanged with three or more views, so that an
            exchange is kept only where it is clearly better over the frames it spans (the
            temporal pass then carries it through frames where both assignments fit, e.g. legs
            crossing). 0.01 fixes at least 80% of one view's swaps on swap scenes with three
            views, where 0.02 left a person's at 73% (docs/benchmarks.md, "The swap
            correction's exchange cost").
        exchange_cost_two_views: the same with two views, where the residual cannot say which
            view is wrong and only the motion decides: on the 2-view demo's detections a lower
            cost exchanged more right joints than wrong ones.
        cap: a joint's residual counts at most this much (one wild joint does not decide).
        motion_weight: weight of the joints' motion between consecutive frames (mean over the
            group's joints and the views) in the temporal pass.
        motion_cap: motion beyond this costs no more (a lost track, a cut).
        half_window: frames on each side whose labels fit the views' geometry around a frame
            (cameras that move, handheld, change it slowly).
    """

    enabled: bool = True
    ratio: float = 0.5
    min_gain: float = 0.01
    cap: float = 0.2
    exchange_cost: float = 0.01
    exchange_cost_two_views: float = 0.02
    motion_weight: float = 4.0
    motion_cap: float = 0.5
    half_window: int = 15


@dataclass
class SwapResult:
    """What :func:`correct_swaps` returns."""

    W: np.ndarray  # (N, V, P, 2) with the exchanges applied
    exchanged: np.ndarray  # (N, V, P) bool: the joint took its twin's place in that view
    groups: list[list[tuple[int, int]]]  # the exchange groups tested, in order
    group_exchanged: np.ndarray  # (N, V, G) bool: the group was exchanged in that view

    @property
    def count(self) -> int:
        """(frame, view, group) exchanges made."""
        return int(self.group_exchanged.sum())


def limb_chains(pairs: list[tuple[int, int]] | tuple[tuple[int, int], ...],
                bones: list[tuple[int, int]] | tuple[tuple[int, int], ...]) -> list[list[tuple[int, int]]]:
    """Left/right pairs grouped into chains: pairs (a, b) and (c, d) belong together when bones join
    a to c and b to d (the two sides of one limb), e.g. shoulder, elbow and paw of the front legs."""
    pairs = [(int(a), int(b)) for a, b in pairs]
    adj = {frozenset((int(a), int(b))) for a, b in bones}
    parent = list(range(len(pairs)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i, (a, b) in enumerate(pairs):
        for j, (c, d) in enumerate(pairs[:i]):
            if ({a, c} in adj and {b, d} in adj) or ({a, d} in adj and {b, c} in adj):
                parent[root(i)] = root(j)
    groups: dict[int, list[tuple[int, int]]] = {}
    for i, pr in enumerate(pairs):
        groups.setdefault(root(i), []).append(pr)
    return list(groups.values())


def exchange_groups(pairs: list[tuple[int, int]] | tuple[tuple[int, int], ...],
                    bones: list[tuple[int, int]] | tuple[tuple[int, int], ...]) -> list[list[tuple[int, int]]]:
    """The exchanges to test, largest first: every pair at once (the whole view mirrored), each
    limb chain (:func:`limb_chains`), each pair alone; without repeats."""
    pairs = [(int(a), int(b)) for a, b in pairs]
    if not pairs:
        return []
    out: list[list[tuple[int, int]]] = []
    for group in [pairs, *limb_chains(pairs, bones), *([pr] for pr in pairs)]:
        if not any(sorted(g) == sorted(group) for g in out):
            out.append(list(group))
    return out


@dataclass
class AffineViews:
    """The views' affine camera geometry around every frame, fitted robustly from the labels.

    ``basis`` (N, 2V, 3): an orthonormal basis of the rank-3 space that the views' centred joints
    span in the frames around each frame (under affine cameras, whatever the shape); ``scale``
    (V,) the pixels per unit of each view's rows (its median box diagonal).
    """

    basis: np.ndarray
    scale: np.ndarray


def view_columns(W: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, V, P, 2) -> (N, 2V, P) each view's joints centred on the joints seen in every view and
    divided by the view's scale (NaN where missing), the space :class:`AffineViews` is fitted in;
    (N, P) bool seen in every view; and (N, V, 2) the centres (pixels)."""
    N, V, P, _ = W.shape
    seen = np.isfinite(W).all(-1).all(1)  # (N, P)
    X = np.asarray(W, np.float64)
    n = np.maximum(seen.sum(-1), 1)[:, None, None]
    centre = np.where(seen[:, None, :, None], X, 0.0).sum(2) / n  # (N, V, 2)
    X = (X - centre[:, :, None]) / scale[None, :, None, None]
    return np.swapaxes(X, -1, -2).reshape(N, 2 * V, P), seen, centre


def fit_affine_views(W: np.ndarray, half_window: int = 15, rounds: int = 2) -> AffineViews:
    """:class:`AffineViews` of ``W`` (N, V, P, 2): per frame, the rank-3 space of the joints seen
    in every view of the frames within ``half_window``, by an SVD reweighted ``rounds`` times so
    that joints far from it (a swap, a wrong detection) weigh less."""
    N, V, P, _ = W.shape
    diag = box_diagonal(W)
    scale = nanmedian(np.where(np.isfinite(diag) & (diag > 0), diag, np.nan), 0)  # NaN: a view never seen
    scale = np.where(np.isfinite(scale), scale, 1.0)
    cols, seen, _ = view_columns(W, scale)
    basis = np.full((N, 2 * V, 3), np.nan)
    for t in range(N):
        lo, hi = max(0, t - half_window), min(N, t + half_window + 1)
        A = np.transpose(cols[lo:hi], (1, 0, 2))[:, seen[lo:hi]]  # (2V, M)
        if A.shape[1] < 4:
            continue
        w = np.ones(A.shape[1])
        for r in range(rounds + 1):
            U = np.linalg.svd(A * w, full_matrices=False)[0][:, :3]
            if r == rounds:
                break
            res = np.linalg.norm(A - U @ (U.T @ A), axis=0)
            w = 1.0 / np.maximum(1.0, res / (2.5 * np.median(res) + 1e-12))
        basis[t] = U
    return AffineViews(basis=basis, scale=scale)


def affine_residual(W: np.ndarray, views: AffineViews) -> np.ndarray:
    """(N, V, P, 2) -> (N, P) each joint's distance to the views' rank-3 space (:class:`AffineViews`)
    in box diagonals (the epipolar distance of two affine views); NaN unless seen in every view."""
    cols, seen, _ = view_columns(W, views.scale)
    U = views.basis  # (N, 2V, 3)
    res = np.linalg.norm(cols - U @ (np.swapaxes(U, -1, -2) @ cols), axis=1)  # (N, P)
    diag = box_diagonal(W).mean(-1) / views.scale.mean()  # (N,) box diagonal in scale units
    with np.errstate(invalid="ignore"):
        return np.where(seen, res / diag[:, None], np.nan)


def _motion(A: np.ndarray, B: np.ndarray, joints: np.ndarray, diag: np.ndarray, cap: float) -> np.ndarray:
    """(N-1,) mean over views and ``joints`` of the capped motion from A[t] to B[t+1] (N, V, P, 2)."""
    d = np.linalg.norm(A[:-1][:, :, joints] - B[1:][:, :, joints], axis=-1) / diag[:-1, :, None]
    d = np.minimum(d, cap)
    m = nanmean(d.reshape(len(d), -1), -1) if d.size else np.zeros(0)  # NaN: no joint seen in both frames
    return np.nan_to_num(m, nan=0.0)


def _viterbi(unary: np.ndarray, pairwise: np.ndarray) -> np.ndarray:
    """(T, K) unary and (T-1, K, K) transition costs -> (T,) the cheapest state sequence."""
    T, K = unary.shape
    cost = unary[0].copy()
    back = np.zeros((T, K), np.int64)
    for t in range(1, T):
        total = cost[:, None] + pairwise[t - 1]  # (K from, K to)
        back[t] = total.argmin(0)
        cost = total.min(0) + unary[t]
    path = np.zeros(T, np.int64)
    path[-1] = int(cost.argmin())
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def correct_swaps(W: np.ndarray, pairs: list[tuple[int, int]] | tuple[tuple[int, int], ...],
                  bones: list[tuple[int, int]] | tuple[tuple[int, int], ...], fixed: np.ndarray | None = None,
                  config: SwapConfig | None = None) -> SwapResult:
    """Exchange left/right groups in single views where the other views say so (module docstring).

    Args:
        W: (N, V, P, 2) consecutive frames' labels in pixels, NaN where missing.
        pairs, bones: the skeleton's left/right pairs and bones.
        fixed: (N, V) bool samples never exchanged (the manual labels).
        config: the thresholds.
    """
    cfg = config or SwapConfig()
    W = np.array(W, np.float32, copy=True)
    N, V, P, _ = W.shape
    groups = exchange_groups(pairs, bones)
    group_exchanged = np.zeros((N, V, len(groups)), bool)
    exchanged = np.zeros((N, V, P), bool)
    if V < 2 or N == 0 or not groups:
        return SwapResult(W, exchanged, groups, group_exchanged)
    fixed = np.zeros((N, V), bool) if fixed is None else np.asarray(fixed, bool)
    diag = box_diagonal(W)  # (N, V), unchanged by an exchange
    diag = np.where(np.isfinite(diag) & (diag > 0), diag, np.nan)
    views = fit_affine_views(W, cfg.half_window)
    exchange_cost = cfg.exchange_cost_two_views if V == 2 else cfg.exchange_cost
    for g, group in enumerate(groups):
        perm = np.arange(P)
        for a, b in group:
            perm[a], perm[b] = b, a
        joints = np.unique(np.asarray(group).ravel())
        # states: 0 as labeled, 1 + v: the group exchanged in view v
        states = [W]
        for v in range(V):
            Ws = W.copy()
            Ws[:, v] = W[:, v][:, perm]
            states.append(Ws)
        with np.errstate(invalid="ignore"):  # frames without the group's joints: NaN
            r = np.stack([nanmean(np.minimum(affine_residual(S, views)[:, joints], cfg.cap), -1)
                          if np.isfinite(S[:, :, joints]).any() else np.full(N, np.nan) for S in states], -1)
        unary = np.where(np.isfinite(r[:, :1]), r[:, :1], 0.0).repeat(1 + V, -1)
        with np.errstate(invalid="ignore"):
            better = (r[:, 1:] < cfg.ratio * r[:, :1]) & (r[:, 1:] < r[:, :1] - cfg.min_gain)
        # an exchange needs both twins in that view, and never touches a manual label
        both = np.isfinite(W[:, :, joints]).all(-1).all(-1)  # (N, V)
        allowed = both & ~fixed
        unary[:, 1:] = np.where(allowed, np.nan_to_num(r[:, 1:], nan=np.inf) + exchange_cost, np.inf)
        if not (allowed & better).any():
            continue
        pairwise = np.stack([np.stack([cfg.motion_weight * _motion(states[i], states[j], joints, diag, cfg.motion_cap)
                                       for j in range(1 + V)], -1) for i in range(1 + V)], -2)  # (N-1, K, K)
        path = _viterbi(unary, pairwise)
        for v in range(V):
            on = path == 1 + v
            if on.any():
                W[on, v] = states[1 + v][on, v]
                group_exchanged[on, v, g] = True
                exchanged[on, v] ^= np.isin(np.arange(P), joints)[None, :]
    return SwapResult(W, exchanged, groups, group_exchanged)
