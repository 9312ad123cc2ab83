"""Outlier filters for multi-view 2D keypoint candidates: the common interface, the
calibrated threshold rule and the baselines the shape prior is measured against.

Every filter scores each sample (frame, view) by the reprojection residual of its joints under
a model, in a scale-free unit: the fraction of the sample's box diagonal (the box of the
filter's reprojection ``W_hat`` over all joints, so a joint that jumped away does not inflate
its own yardstick). ``fit(W, trusted)`` learns whatever the model needs and calibrates the
accept threshold on the trusted samples; ``score(W)`` returns a :class:`FilterResult`. Every
filter is an :class:`OutlierFilter`; the bootstrap loop takes any of them (``bootstrap.filter``:
a ``class_path`` and the filter's own ``init_args``) and refits a fresh copy each iteration
(:meth:`OutlierFilter.for_run`).

Baselines:

* :class:`TriangulationFilter`: DLT triangulation with known cameras, reprojected.
* :class:`TomasiKanadeFilter`: rank-3 factorisation of each frame across its views.
* :class:`MultiViewPCAFilter`: a rank-3 affine subspace of the stacked views' coordinates of a
  joint, fitted on the trusted frames (as Lightning Pose does; assumes static cameras).
* :class:`LowRankFilter`: a linear non-rigid shape basis of rank 3K with a free camera per
  sample, fitted on every sample given to ``fit`` (missing entries filled iteratively).
"""

from __future__ import annotations

import abc
import copy
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
import torch

from mbw.boxes import box_diagonal
from mbw.errors import ConfigError
from mbw.geometry import factorize_views, triangulate_dlt, upright_rotation

__all__ = [
    "FilterResult",
    "FitContext",
    "LowRankFilter",
    "MultiViewPCAFilter",
    "OutlierFilter",
    "PassThroughFilter",
    "ThresholdRule",
    "TomasiKanadeFilter",
    "TriangulationFilter",
    "calibrate_threshold",
    "joint_scales",
    "standardize",
    "make_result",
    "residual_fraction",
    "sample_scores",
    "check_reduce",
]


@dataclass
class FilterResult:
    """Scores of N frames x V views x P joints under one filter."""

    W_hat: np.ndarray  # (N, V, P, 2) reprojected (denoised) 2D, pixels
    residual: np.ndarray  # (N, V, P) residual, fraction of the sample's box diagonal, NaN where missing
    score: np.ndarray  # (N, V) per-sample uncertainty (reduction of residual over present joints)
    accept: np.ndarray  # (N, V) bool: score <= threshold and enough joints present
    threshold: float  # the calibrated threshold used
    S: np.ndarray | None = None  # (N, P, 3) 3D per frame (canonical, up to similarity)
    code: np.ndarray | None = None  # (N, K) the prior's pooled code
    #: (N, V, P, 2) the full reprojection of ``S`` through each view's camera (``W_hat`` may
    #: keep candidate joints): ``W_reproj = s * S @ R.T + t``; None for filters without 3D
    W_reproj: np.ndarray | None = None
    #: weak-perspective camera of each sample: ``R`` (N, V, 2, 3) orthonormal rows, ``s`` (N, V)
    #: pixels per unit of ``S``, ``t`` (N, V, 2) pixels; None for filters without cameras
    cameras: dict[str, np.ndarray] | None = None

    def upright(self) -> FilterResult:
        """Turn each frame's ``S`` and its cameras' ``R`` together so that +z is the cameras' mean
        "up" (:func:`mbw.geometry.upright_rotation`); the projections do not change. In place;
        returns ``self``. A result without 3D or cameras is left as it is."""
        if self.S is None or self.cameras is None or "R" not in self.cameras:
            return self
        R = torch.as_tensor(np.asarray(self.cameras["R"], np.float64))  # (N, V, 2, 3), NaN: no camera
        Q = upright_rotation(torch.nan_to_num(R), torch.isfinite(R).all(-1).all(-1)).numpy()  # (N, 3, 3)
        self.S = np.einsum("npj,nij->npi", self.S, Q).astype(np.asarray(self.S).dtype)
        self.cameras = {**self.cameras, "R": np.einsum("nvaj,nij->nvai", R.numpy(), Q).astype(self.cameras["R"].dtype)}
        return self


@dataclass(frozen=True)
class FitContext:
    """What a run knows that a filter may use when it is fitted (:meth:`OutlierFilter.for_run`).

    Attributes:
        logger: where a filter that trains writes its training curve (a Lightning logger), or None.
        accelerator: the device a filter that trains uses (the loop passes its trainer's); None
            keeps the filter's own setting.
        devices: the device indices or count that go with ``accelerator``.
        proj: known cameras, (N, V, 3, 4) or (V, 3, 4) (a synthetic scene's ground truth), or None.
    """

    logger: Any = None
    accelerator: str | None = None
    devices: int | list[int] = 1
    proj: np.ndarray | None = None


class OutlierFilter(abc.ABC):
    """What the bootstrap loop needs from a filter (the shape prior and every baseline).

    Attributes:
        threshold: the accept threshold on sample scores, box-diagonal units (set by :meth:`fit`).
        history: the training curve of a filter that trains (list of dicts, the last one is
            reported), empty for the others.
        fit_summary: scalars about the last :meth:`fit` that the run reports as ``prior/KEY``
            (the shape prior: each restart's validation error and the one kept), empty for others.
    """

    threshold: float = float("inf")
    history: Sequence[dict[str, float]] = ()
    fit_summary: Mapping[str, float] = MappingProxyType({})

    @abc.abstractmethod
    def fit(self, W: np.ndarray, trusted: np.ndarray) -> OutlierFilter:
        """Learn the model from candidates ``W`` (N, V, P, 2) whose ``trusted`` (N, V) samples are
        labels, calibrate :attr:`threshold` on the trusted samples; returns ``self``."""

    @abc.abstractmethod
    def score(self, W: np.ndarray) -> FilterResult:
        """Score every sample of ``W`` (N, V, P, 2) under the fitted model."""

    def for_run(self, context: FitContext) -> OutlierFilter:
        """A fresh, unfitted copy of this filter set up with what the run knows (``context``);
        the loop fits one per iteration and leaves ``self`` as it was."""
        return copy.deepcopy(self)

    def frames_needed(self) -> int:
        """Fewest frames with trusted samples :meth:`fit` accepts (0: no minimum); the loop checks
        the manual labels against it before any work."""
        return 0


@dataclass
class ThresholdRule:
    """How the accept threshold is calibrated from trusted samples' scores.

    * ``mode='quantile'``: ``max(floor, factor * quantile(scores, q))``;
    * ``mode='mad'``: ``max(floor, median + k * 1.4826 * MAD)``;
    * ``mode='fixed'``: ``value`` (absolute, in box-diagonal units).

    Scores are fractions of the box diagonal; ``floor`` keeps a handful of very well fitted
    trusted samples from producing a threshold that rejects everything.
    """

    mode: Literal["quantile", "mad", "fixed"] = "quantile"
    q: float = 0.95
    factor: float = 1.0
    k: float = 3.0
    floor: float = 0.03
    value: float | None = None


def calibrate_threshold(scores: np.ndarray, rule: ThresholdRule | None = None) -> float:
    """The accept threshold from trusted scores (any shape, NaN ignored) under ``rule``."""
    rule = rule or ThresholdRule()
    if rule.mode == "fixed":
        if rule.value is None:
            raise ValueError("ThresholdRule(mode='fixed') needs a value")
        return float(rule.value)
    s = np.asarray(scores, np.float64).ravel()
    s = s[np.isfinite(s)]
    if s.size == 0:
        return float(rule.floor)
    if rule.mode == "quantile":
        thr = rule.factor * float(np.quantile(s, rule.q))
    elif rule.mode == "mad":
        med = float(np.median(s))
        thr = med + rule.k * 1.4826 * float(np.median(np.abs(s - med)))
    else:
        raise ValueError(f"unknown threshold mode {rule.mode!r} (use 'quantile', 'mad' or 'fixed')")
    return float(max(rule.floor, thr))


def residual_fraction(W: np.ndarray, W_hat: np.ndarray) -> np.ndarray:
    """Per-joint residual (N, V, P) as a fraction of the box diagonal of ``W_hat``
    (of ``W`` where ``W_hat`` has no finite joint); NaN where ``W`` is missing."""
    diag = box_diagonal(W_hat)
    diag = np.where(np.isfinite(diag) & (diag > 0), diag, box_diagonal(W))
    with np.errstate(invalid="ignore", divide="ignore"):
        res = np.linalg.norm(W - W_hat, axis=-1) / diag[..., None]
    return np.where(np.isfinite(W).all(-1), res, np.nan).astype(np.float32)


def check_reduce(reduce: str) -> str:
    """``reduce`` if it names a score reduction of :func:`sample_scores` ('max', 'mean' or 'qXX'
    with 0 <= XX <= 100), else a :class:`~mbw.errors.ConfigError` (a pattern, so not a Literal)."""
    if reduce in ("max", "mean"):
        return reduce
    try:
        q = float(reduce[1:]) if reduce.startswith("q") else float("nan")
    except ValueError:
        q = float("nan")
    if not 0 <= q <= 100:
        raise ConfigError(f"unknown score reduction {reduce!r} (use 'max', 'mean' or 'qXX', e.g. 'q90')")
    return reduce


def sample_scores(residual: np.ndarray, reduce: str = "max") -> np.ndarray:
    """(N, V, P) residuals -> (N, V) scores: 'max', 'mean' or 'qXX' (e.g. 'q90'); NaN where the
    sample has no scored joint."""
    r = np.asarray(residual, np.float64)
    ok = np.isfinite(r).any(-1)
    filled = np.where(np.isfinite(r), r, -np.inf)
    if reduce == "max":
        out = filled.max(-1)
    elif reduce == "mean":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out = np.nanmean(np.where(np.isfinite(r), r, np.nan), -1)
    elif reduce.startswith("q"):
        q = float(reduce[1:]) / 100.0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out = np.nanquantile(np.where(np.isfinite(r), r, np.nan), q, axis=-1)
    else:
        raise ValueError(f"unknown score reduction {reduce!r} (use 'max', 'mean' or 'qXX')")
    return np.where(ok, out, np.nan).astype(np.float32)


def joint_scales(residual: np.ndarray, floor: float = 0.1) -> np.ndarray:
    """Typical residual per (view, joint): the median over samples of ``residual`` (N, V, P),
    floored at ``floor`` times its mean -> (V, P). Models with systematic errors (weak
    perspective on wide lenses, say) leave larger residuals on some joints in some views."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        sig = np.nanmedian(np.asarray(residual, np.float64), axis=0)  # (V, P)
    mean = np.nanmean(sig) if np.isfinite(sig).any() else 1.0
    sig = np.where(np.isfinite(sig), sig, mean)
    return np.maximum(sig, floor * mean).astype(np.float32)


def standardize(residual: np.ndarray, scale: np.ndarray | None) -> np.ndarray:
    """``residual`` (N, V, P) divided by ``scale`` ((V, P) or (P,)) and multiplied by its mean,
    so it stays in box-diagonal units; unchanged when ``scale`` is None or does not fit."""
    if scale is None:
        return residual
    scale = np.asarray(scale, np.float32)
    if scale.shape != residual.shape[1:]:
        scale = (
            scale.reshape(-1, residual.shape[-1]).mean(0) if scale.shape[-1] == residual.shape[-1] else None
        )
        if scale is None:
            return residual
    return residual * (float(np.mean(scale)) / scale)


def make_result(
    W: np.ndarray,
    W_hat: np.ndarray,
    threshold: float,
    reduce: str = "max",
    min_joint_fraction: float = 0.5,
    S: np.ndarray | None = None,
    code: np.ndarray | None = None,
    joint_scale: np.ndarray | None = None,
    denoise_factor: float | None = None,
) -> FilterResult:
    """Build a :class:`FilterResult` from candidates ``W`` and reprojections ``W_hat``.

    ``residual`` is always the raw box-diagonal fraction. The score reduces the residual after
    :func:`standardize` with ``joint_scale`` (when given). ``denoise_factor`` = None returns
    the reprojection as ``W_hat``; a number ``f`` returns the candidates with only the joints
    whose standardized residual exceeds ``f * threshold`` (and the missing ones) replaced by
    the reprojection.
    """
    residual = residual_fraction(W, W_hat)
    std = standardize(residual, joint_scale)
    score = sample_scores(std, reduce)
    present = np.isfinite(W).all(-1).mean(-1)  # (N, V)
    accept = np.isfinite(score) & (score <= threshold) & (present >= min_joint_fraction)
    out = W_hat
    if denoise_factor is not None and np.isfinite(threshold):
        keep = np.isfinite(std) & (std <= denoise_factor * threshold)
        out = np.where(keep[..., None], W, W_hat)
    return FilterResult(
        W_hat=out.astype(np.float32),
        residual=residual,
        score=score,
        accept=accept,
        threshold=float(threshold),
        S=S,
        code=code,
    )


def _check_w(W: np.ndarray) -> np.ndarray:
    W = np.asarray(W, np.float32)
    if W.ndim != 4 or W.shape[-1] != 2:
        raise ValueError(f"W must be (N, V, P, 2), got {W.shape}")
    return W


def _trusted_scores(result: FilterResult, trusted: np.ndarray) -> np.ndarray:
    return result.score[np.asarray(trusted, bool)]


_RULE = ThresholdRule()


class _Baseline(OutlierFilter):
    """Shared fit/score logic: subclasses implement :meth:`reproject`.

    Args:
        threshold: how the accept threshold is calibrated on the trusted samples' scores.
        reduce: a sample's score from its joints' residuals (:func:`sample_scores`).
    """

    def __init__(self, threshold: ThresholdRule = _RULE, reduce: str = "max") -> None:
        self.rule = copy.deepcopy(threshold)
        self.reduce = check_reduce(reduce)
        self.threshold = float(self.rule.floor)

    @abc.abstractmethod
    def reproject(self, W: np.ndarray) -> np.ndarray:
        """The model's reprojection of candidates: (N, V, P, 2) -> (N, V, P, 2)."""

    def _fit_model(self, W: np.ndarray, trusted: np.ndarray) -> None:
        """Learn model parameters (default: nothing to learn)."""
        return None

    def fit(self, W: np.ndarray, trusted: np.ndarray) -> _Baseline:
        W = _check_w(W)
        trusted = np.asarray(trusted, bool)
        self._fit_model(W, trusted)
        res = make_result(W, self.reproject(W), np.inf, self.reduce)
        self.threshold = calibrate_threshold(_trusted_scores(res, trusted), self.rule)
        return self

    def score(self, W: np.ndarray) -> FilterResult:
        W = _check_w(W)
        return make_result(W, self.reproject(W), self.threshold, self.reduce)


class TriangulationFilter(_Baseline):
    """Triangulate every joint from all views with known cameras ``proj`` ((N, V, 3, 4) or
    (V, 3, 4)) by DLT and reproject it; joints seen in fewer than 2 views get NaN residual.
    In the loop the cameras come from the scene's ground truth (:class:`FitContext`)."""

    def __init__(self, proj: np.ndarray | None = None, threshold: ThresholdRule = _RULE,
                 reduce: str = "max") -> None:
        super().__init__(threshold, reduce)
        self.proj = None if proj is None else np.asarray(proj, np.float64)

    def for_run(self, context: FitContext) -> TriangulationFilter:
        out = copy.deepcopy(self)
        if context.proj is not None:
            out.proj = np.asarray(context.proj, np.float64)
        if out.proj is None:
            raise ConfigError("filter TriangulationFilter needs known cameras (a synthetic scene's ground truth)")
        return out

    def reproject(self, W: np.ndarray) -> np.ndarray:
        if self.proj is None:
            raise RuntimeError("TriangulationFilter has no cameras: pass proj")
        Wt = torch.as_tensor(W, dtype=torch.float64)
        P = torch.as_tensor(self.proj, dtype=torch.float64)
        X = triangulate_dlt(Wt, P)  # (N, P, 3)
        Pm = P if P.ndim == 4 else P.unsqueeze(0).expand(W.shape[0], *P.shape)
        Xh = torch.cat([X, torch.ones_like(X[..., :1])], -1)  # (N, P, 4)
        x = torch.einsum("nvij,npj->nvpi", Pm, Xh)  # (N, V, P, 3)
        return (x[..., :2] / x[..., 2:3]).numpy().astype(np.float32)


class TomasiKanadeFilter(_Baseline):
    """Rank-3 Tomasi-Kanade factorisation of each frame across its views (needs >= 2 views)."""

    def reproject(self, W: np.ndarray) -> np.ndarray:
        _, _, _, W_hat = factorize_views(torch.as_tensor(W, dtype=torch.float64), rank=3)
        return W_hat.numpy().astype(np.float32)


class MultiViewPCAFilter(_Baseline):
    """Rank-``rank`` affine subspace of the 2V stacked coordinates of each joint (Lightning
    Pose's multi-view PCA), fitted on the joints of trusted frames seen in every view. A joint
    is reconstructed from its present coordinates by least squares (NaN when fewer than
    ``rank`` coordinates are present)."""

    def __init__(self, rank: int = 3, threshold: ThresholdRule = _RULE, reduce: str = "max") -> None:
        super().__init__(threshold, reduce)
        self.rank = rank
        self.mean: np.ndarray | None = None  # (2V,)
        self.basis: np.ndarray | None = None  # (2V, rank)

    @staticmethod
    def _stack(W: np.ndarray) -> np.ndarray:  # (N, V, P, 2) -> (N, P, 2V)
        N, V, P, _ = W.shape
        return W.transpose(0, 2, 1, 3).reshape(N, P, 2 * V)

    def _fit_model(self, W: np.ndarray, trusted: np.ndarray) -> None:
        X = self._stack(np.where(trusted[:, :, None, None], W, np.nan)).reshape(-1, 2 * W.shape[1])
        X = X[np.isfinite(X).all(-1)].astype(np.float64)
        if X.shape[0] <= self.rank:
            raise ValueError(
                f"multi-view PCA needs more than {self.rank} fully seen trusted joints, got {X.shape[0]}"
            )
        self.mean = X.mean(0)
        _, _, vt = np.linalg.svd(X - self.mean, full_matrices=False)
        self.basis = vt[: self.rank].T

    def reproject(self, W: np.ndarray) -> np.ndarray:
        if self.basis is None or self.mean is None:
            raise RuntimeError("call fit() before score()")
        N, V, P, _ = W.shape
        X = self._stack(W).astype(np.float64)  # (N, P, 2V)
        ok = np.isfinite(X)
        Xc = np.where(ok, X - self.mean, 0.0)
        A = self.basis[None, None] * ok[..., None]  # (N, P, 2V, r)
        AtA = np.einsum("npki,npkj->npij", A, A) + 1e-9 * np.eye(self.rank)
        coef = np.linalg.solve(AtA, np.einsum("npki,npk->npi", A, Xc)[..., None])[..., 0]
        rec = coef @ self.basis.T + self.mean  # (N, P, 2V)
        rec = np.where((ok.sum(-1) >= self.rank)[..., None], rec, np.nan)
        return rec.reshape(N, P, V, 2).transpose(0, 2, 1, 3).astype(np.float32)


class LowRankFilter(_Baseline):
    """Linear non-rigid shape basis of rank ``rank`` (3K for K basis shapes) with a free affine
    camera per sample, fitted on every sample given to :meth:`fit` (missing entries filled by
    alternating SVD, ``iters`` rounds). Each sample's 2D rows are centred and scaled first; a
    constant row absorbs the translation."""

    def __init__(self, rank: int = 6, iters: int = 20, threshold: ThresholdRule = _RULE, reduce: str = "max") -> None:
        super().__init__(threshold, reduce)
        self.rank, self.iters = rank, iters
        self.basis: np.ndarray | None = None  # (rank + 1, P)

    @staticmethod
    def _rows(W: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, V, P, 2) -> rows (M, P) of centred, scaled coordinates, with centre and scale."""
        ok = np.isfinite(W).all(-1, keepdims=True)
        n = np.maximum(ok.sum(-2), 1)  # (N, V, 1)
        c = np.where(ok, W, 0).sum(-2) / n  # (N, V, 2)
        d = np.where(ok, W - c[..., None, :], 0)
        s = np.sqrt((d**2).sum((-1, -2)) / n[..., 0])  # (N, V)
        s = np.where(s > 1e-9, s, 1.0)
        X = np.where(ok, d / s[..., None, None], np.nan)  # (N, V, P, 2)
        N, V, P, _ = W.shape
        return X.transpose(0, 1, 3, 2).reshape(N * V * 2, P), c, s

    def _fit_model(self, W: np.ndarray, trusted: np.ndarray) -> None:
        X, _, _ = self._rows(W.astype(np.float64))
        X = X[np.isfinite(X).any(-1)]
        ok = np.isfinite(X)
        Xf = np.where(ok, X, 0.0)
        r = min(self.rank, min(X.shape) - 1)
        for _ in range(self.iters):
            u, sv, vt = np.linalg.svd(Xf, full_matrices=False)
            rec = (u[:, :r] * sv[:r]) @ vt[:r]
            Xf = np.where(ok, X, rec)
        _, _, vt = np.linalg.svd(Xf, full_matrices=False)
        self.basis = np.concatenate([vt[:r], np.ones((1, X.shape[1])) / np.sqrt(X.shape[1])], 0)

    def reproject(self, W: np.ndarray) -> np.ndarray:
        if self.basis is None:
            raise RuntimeError("call fit() before score()")
        N, V, P, _ = W.shape
        X, c, s = self._rows(W.astype(np.float64))  # (M, P)
        ok = np.isfinite(X)
        B = self.basis  # (r+1, P)
        A = ok[:, None, :] * B[None]  # (M, r+1, P)
        AtA = A @ B.T[None] + 1e-9 * np.eye(B.shape[0])
        coef = np.linalg.solve(AtA, (A * np.where(ok, X, 0)[:, None, :]).sum(-1)[..., None])[..., 0]
        rec = coef @ B  # (M, P)
        rec = rec.reshape(N, V, 2, P).transpose(0, 1, 3, 2)  # (N, V, P, 2)
        return (rec * s[..., None, None] + c[..., None, :]).astype(np.float32)


class PassThroughFilter(OutlierFilter):
    """No filter: every candidate with enough joints is accepted as it is (a baseline).

    Args:
        min_joint_fraction: a sample needs at least this fraction of its joints present.
    """

    def __init__(self, min_joint_fraction: float = 0.5) -> None:
        self.min_joint_fraction = min_joint_fraction

    def fit(self, W: np.ndarray, trusted: np.ndarray) -> PassThroughFilter:
        return self

    def score(self, W: np.ndarray) -> FilterResult:
        present = np.isfinite(W).all(-1)
        residual = np.where(present, 0.0, np.nan).astype(np.float32)
        score = np.where(present.any(-1), 0.0, np.nan).astype(np.float32)
        accept = present.mean(-1) >= self.min_joint_fraction
        return FilterResult(W_hat=W.copy(), residual=residual, score=score, accept=accept,
                            threshold=self.threshold, S=None, code=None)
