"""The linear rank-3K multi-view NRSfM baseline: recovers a low-rank sequence's 3D from three
views, ignores missing joints, resists gross outliers with the robust loss."""

from __future__ import annotations

import numpy as np
import torch

from mbw.lowrank import low_rank_nrsfm, mean_shape_from_views
from mbw.metrics import pa_mpjpe


def _scene(frames: int = 40, joints: int = 8, seed: int = 0, views: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(joints, 3))
    basis = rng.normal(size=(2, joints, 3)) * 0.4
    t = np.linspace(0, 4 * np.pi, frames)
    S = base + np.einsum("nk,kpd->npd", np.stack([np.sin(0.7 * t), np.cos(1.3 * t)], 1), basis)
    Ws = []
    for _ in range(views):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        Ws.append(100 * S @ q[:2].T + 300)
    return np.stack(Ws, 1).astype(np.float32), S


def test_recovers_a_low_rank_sequence_from_three_views() -> None:
    torch.set_num_threads(1)
    W, S = _scene()
    radius = np.linalg.norm(S - S.mean(1, keepdims=True), axis=-1).mean()
    W[3, 0, 2] = np.nan
    fit = low_rank_nrsfm(W, num_basis=2, steps=600)
    assert fit.S.shape == S.shape and fit.basis.shape == (2, 8, 3) and fit.code.shape == (40, 2)
    assert pa_mpjpe(fit.S, S) / radius < 0.08
    present = np.isfinite(W).all(-1)
    err = np.linalg.norm(fit.W_hat - W, axis=-1)[present]
    assert np.median(err) < 1.0  # pixels, of a ~200 px shape
    assert np.isfinite(fit.W_hat[3, 0, 2]).all()  # the missing joint is reprojected
    # W_hat is S through each sample's weak-perspective camera
    rec = fit.s[..., None, None] * np.einsum("nvij,npj->nvpi", fit.R, fit.S) + fit.t[:, :, None]
    np.testing.assert_allclose(rec, fit.W_hat, atol=1e-6)
    # one rigid mean shape is worse than the fitted shape space
    const = low_rank_nrsfm(W, num_basis=0, steps=600)
    assert pa_mpjpe(const.S, S) > 2 * pa_mpjpe(fit.S, S)


def test_robust_loss_ignores_gross_outliers() -> None:
    W, S = _scene(seed=1)
    rng = np.random.default_rng(0)
    bad = rng.random(W.shape[:2]) < 0.2
    Wc = W.copy()
    Wc[bad, rng.integers(0, 8)] += 80.0
    robust = low_rank_nrsfm(Wc, num_basis=2, steps=400, loss="gm", scale=0.1)
    plain = low_rank_nrsfm(Wc, num_basis=2, steps=400, loss="l2")
    assert pa_mpjpe(robust.S, S) < pa_mpjpe(plain.S, S)


def test_mean_shape_needs_two_full_views() -> None:
    W, _ = _scene(frames=10)
    assert mean_shape_from_views(W[:, :1]) is None
    m = mean_shape_from_views(W)
    assert m.shape == (8, 3) and abs(np.sqrt((m ** 2).sum(-1).mean()) - 1) < 1e-6
