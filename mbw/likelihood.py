"""The per-joint likelihood: the probability that a pseudo-label joint is right.

Pure numpy. A joint's evidence is its residual under the shape prior as a fraction of the
filter's threshold (``ratio``: 1 at the threshold) and, for a detection, the detector's heatmap
peak (``peak`` in [0, 1]). :class:`LikelihoodModel` maps them to a probability with a
logistic model (Platt scaling) on ``log(ratio)`` and ``peak``; :func:`fit_likelihood` fits
one from joints whose truth is known (``benchmarks/likelihood.py`` fits the defaults on a
synthetic scene and measures their calibration on other scenes; see docs/benchmarks.md;
``mbw evaluate --fit-likelihood`` refits them on a run with ground truth) and :func:`calibration`
measures how well a probability is calibrated (``mbw evaluate`` reports it).
"Right" means within 5% of the sample's box diagonal of the true position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the smallest residual ratio the model sees (log(0) is not a feature)
_MIN_RATIO = 1e-3


@dataclass
class LikelihoodModel:
    """``P(right) = sigmoid(bias + residual * log(ratio) + peak * heatmap_peak)`` for detections,
    ``sigmoid(flow_bias + flow_residual * log(ratio))`` for joints without a heatmap (flow tracks,
    earlier labels). The defaults are fitted by ``benchmarks/likelihood.py`` on iterations 0 and 1
    of the demo (scene seed 0; docs/benchmarks.md, "Per-joint likelihood")."""

    bias: float = -3.583
    residual: float = -0.389
    peak: float = 4.961
    flow_bias: float = 1.774
    flow_residual: float = -0.478

    def __call__(self, ratio: np.ndarray, peak: np.ndarray | None = None) -> np.ndarray:
        """(...) residual ratios and heatmap peaks (NaN: no heatmap) -> (...) float32 in (0, 1),
        NaN where the ratio is NaN."""
        x = np.log(np.clip(np.asarray(ratio, np.float64), _MIN_RATIO, None))
        flow = self.flow_bias + self.flow_residual * x
        if peak is None:
            z = flow
        else:
            c = np.asarray(peak, np.float64)
            det = self.bias + self.residual * x + self.peak * np.nan_to_num(c)
            z = np.where(np.isfinite(c), det, flow)
        with np.errstate(over="ignore"):
            return (1.0 / (1.0 + np.exp(-z))).astype(np.float32)


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-3, iters: int = 50) -> np.ndarray:
    """Logistic regression by Newton's method (IRLS): X (M, D) with a bias column, y (M,) in {0, 1}
    -> (D,) coefficients; ``l2`` keeps a separable set finite."""
    w = np.zeros(X.shape[1])
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-(X @ w)))
        g = X.T @ (p - y) + l2 * w
        H = (X * (p * (1 - p))[:, None]).T @ X + l2 * np.eye(len(w))
        step = np.linalg.solve(H, g)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


#: the fewest joints with known truth, some right and some wrong, that a part of the model is fitted on
MIN_FIT_JOINTS = 10


def fitted_parts(ratio: np.ndarray, peak: np.ndarray, right: np.ndarray) -> tuple[bool, bool]:
    """Whether :func:`fit_likelihood` fits the detection part and the flow part on these joints:
    each needs :data:`MIN_FIT_JOINTS` joints with a finite ratio, some right and some wrong (the
    other part keeps its defaults)."""
    ratio, conf, y = (np.asarray(a, np.float64).ravel() for a in (ratio, peak, right))
    ok = np.isfinite(ratio) & np.isfinite(y)
    det, flow = ok & np.isfinite(conf), ok & ~np.isfinite(conf)
    enough = [bool(m.sum() >= MIN_FIT_JOINTS and 0 < y[m].mean() < 1) for m in (det, flow)]
    return enough[0], enough[1]


def fit_likelihood(ratio: np.ndarray, peak: np.ndarray, right: np.ndarray) -> LikelihoodModel:
    """Fit both parts of a :class:`LikelihoodModel` on joints with known truth (a part without
    enough joints keeps its defaults: :func:`fitted_parts`).

    Args:
        ratio: (M,) residual / threshold.
        peak: (M,) heatmap peak, NaN for joints without a heatmap (fit the flow part).
        right: (M,) bool, the joint is within 5% of the box diagonal of the truth.
    """
    fit_det, fit_flow = fitted_parts(ratio, peak, right)
    ratio, conf, y = (np.asarray(a, np.float64).ravel() for a in (ratio, peak, right))
    ok = np.isfinite(ratio) & np.isfinite(y)
    x = np.log(np.clip(ratio, _MIN_RATIO, None))
    model = LikelihoodModel()
    det = ok & np.isfinite(conf)
    if fit_det:
        b, r, c = fit_logistic(np.stack([np.ones(det.sum()), x[det], conf[det]], 1), y[det])
        model.bias, model.residual, model.peak = float(b), float(r), float(c)
    flow = ok & ~np.isfinite(conf)
    if fit_flow:
        b, r = fit_logistic(np.stack([np.ones(flow.sum()), x[flow]], 1), y[flow])
        model.flow_bias, model.flow_residual = float(b), float(r)
    return model


def calibration(prob: np.ndarray, right: np.ndarray, bins: int = 10) -> tuple[float, np.ndarray]:
    """Expected calibration error of ``prob`` against ``right`` and the (bins, 3) table of mean
    probability, observed frequency and count per equal-width bin."""
    p, y = np.asarray(prob, np.float64).ravel(), np.asarray(right, np.float64).ravel()
    ok = np.isfinite(p) & np.isfinite(y)
    p, y = p[ok], y[ok]
    idx = np.minimum((p * bins).astype(int), bins - 1)
    table = np.zeros((bins, 3))
    for b in range(bins):
        m = idx == b
        table[b] = (p[m].mean(), y[m].mean(), m.sum()) if m.any() else (np.nan, np.nan, 0)
    filled = table[:, 2] > 0
    ece = float((table[filled, 2] * np.abs(table[filled, 0] - table[filled, 1])).sum() / max(1, len(p)))
    return ece, table
