"""Tests of the NRSfM prior's layers and LightningModule: shapes, masks, pooling, roll
equivariance and the robust camera solve."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import Tensor

from mbw.models.nrsfm import NRSfMPrior, PriorModelConfig, robust_loss
from mbw.models.nrsfm_layers import (
    BlockSparseEncoder,
    denormalize_2d,
    factorize_code,
    normalize_2d,
    pool_views,
    robust_onp,
)


def block_shrink(psi: Tensor, threshold: Tensor, eps: float = 1e-9) -> Tensor:
    """Block soft threshold, the reference the encoder's fused shrink equals: psi (B, K, 3, 2),
    threshold (K,) >= 0 -> (B, K, 3, 2). Each 3x2 block is scaled by ``relu(|block|_F - threshold) / |block|_F``."""
    norm = (psi * psi).sum((-1, -2)).add(eps).sqrt()  # (B, K)
    gain = torch.relu(norm - threshold) / norm
    return psi * gain[..., None, None]


def _rot(a: float, b: float, c: float) -> np.ndarray:
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rx = np.array([[1, 0, 0], [0, cc, -sc], [0, sc, cc]])
    return rz @ ry @ rx


def _views(frames: int = 8, views: int = 2, joints: int = 9, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    S = rng.normal(size=(frames, joints, 3))
    Rs = [_rot(*rng.uniform(-np.pi, np.pi, 3)) for _ in range(views)]
    W = np.stack([80 * S @ R[:2].T + 200 for R in Rs], 1)
    return torch.tensor(W, dtype=torch.float32)


@pytest.fixture(scope="module", params=["gram", "factor"])
def model(request) -> NRSfMPrior:
    torch.manual_seed(0)
    m = NRSfMPrior(9, PriorModelConfig(dims=(16, 12), bottleneck=6, code_head=request.param))
    return m.eval()


def test_normalize_roundtrip_and_missing() -> None:
    W = _views()
    W[0, 0, 3] = float("nan")
    mask = torch.isfinite(W).all(-1)
    w, c, s = normalize_2d(W, mask)
    assert torch.isfinite(w).all() and (w[0, 0, 3] == 0).all()
    m = mask.unsqueeze(-1).float()
    assert torch.allclose((w * m).sum(-2), torch.zeros(1), atol=1e-4)
    rms = ((w * w).sum(-1) * mask).sum(-1) / mask.sum(-1)
    assert torch.allclose(rms, torch.ones_like(rms), atol=1e-4)
    back = denormalize_2d(w, c, s)
    assert torch.allclose(back[mask], W[mask], atol=1e-3)


def test_forward_shapes(model: NRSfMPrior) -> None:
    W = _views(5, 3)
    out = model(W)
    assert out.S.shape == (5, 9, 3) and out.code.shape == (5, 6)
    assert out.view_code.shape == (5, 3, 6) and out.R.shape == (5, 3, 2, 3)
    assert out.W_hat.shape == W.shape and out.residual.shape == (5, 3, 9)
    assert torch.isfinite(out.W_hat).all() and torch.isfinite(out.residual).all()
    rrt = out.R @ out.R.transpose(-1, -2)
    assert torch.allclose(rrt, torch.eye(2).expand_as(rrt), atol=1e-4)


def test_missing_joint_changes_only_its_view(model: NRSfMPrior) -> None:
    W = _views(4, 2)
    base = model.infer(W)
    W2 = W.clone()
    W2[:, 1, 2] = float("nan")
    out = model.infer(W2)
    assert torch.allclose(out.view_code[:, 0], base.view_code[:, 0], atol=1e-5)
    assert not torch.allclose(out.view_code[:, 1], base.view_code[:, 1], atol=1e-5)
    assert torch.isnan(out.residual[:, 1, 2]).all() and torch.isfinite(out.W_hat[:, 1, 2]).all()
    assert torch.isfinite(out.residual[:, 1, [0, 1, 3]]).all()


def test_missing_view_does_not_pull_code_to_zero(model: NRSfMPrior) -> None:
    W = _views(4, 2)
    single = model(W[:, :1])
    dup = model(torch.stack([W[:, 0], W[:, 0]], 1))
    absent = W.clone()
    absent[:, 1] = float("nan")
    miss = model(absent)
    assert torch.allclose(single.code, dup.code, atol=1e-5)
    assert torch.allclose(single.code, miss.code, atol=1e-5)
    assert single.code.abs().sum() > 0
    assert torch.allclose(single.S, miss.S, atol=1e-5)


def test_pool_views_weighted_mean() -> None:
    code = torch.tensor([[[1.0, 2.0], [3.0, 4.0], [100.0, 100.0]]])
    w = torch.tensor([[1.0, 1.0, 0.0]])
    assert torch.allclose(pool_views(code, w), torch.tensor([[2.0, 3.0]]), atol=1e-6)


def test_roll_and_mirror_equivariance(model: NRSfMPrior) -> None:
    W = _views(3, 2)
    a = 0.7
    Q = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    for M in (Q, torch.tensor([[-1.0, 0.0], [0.0, 1.0]])):
        W2 = W.clone()
        W2[:, 0] = W[:, 0] @ M.T + 17.0
        o1, o2 = model(W), model(W2)
        assert torch.allclose(o1.view_code, o2.view_code, atol=1e-4)
        assert torch.allclose(o2.W_hat[:, 0], o1.W_hat[:, 0] @ M.T + 17.0, atol=1e-2)


def test_encoder_blocks_follow_the_block_sparse_definition() -> None:
    """blocks() (the (B, 6, k) layout the layers compute in) is the definition: layer 1
    Psi[k] = sum_p D1[p, :, k] w[p, :] (times the mask gain), then block shrink and
    Psi_{i+1}[k] = sum_j D[j, k] Psi_i[j]; forward() is the same in (B, k, 3, 2)."""
    torch.manual_seed(2)
    enc = BlockSparseEncoder(7, [12, 8, 5]).double()
    with torch.no_grad():
        for raw in enc.raw_thresholds:
            raw.normal_()
        enc.mask_gain.weight.normal_()
    w = torch.randn(4, 7, 2, dtype=torch.float64)
    mask = torch.rand(4, 7) > 0.3
    m = mask.double()
    psi = torch.einsum("bpc,pak->bkac", w * m[..., None], enc.d1)
    psi = psi * torch.exp(enc.mask_gain(1.0 - m).clamp(-5, 5))[..., None, None]
    for d, raw in zip(enc.dicts, enc.raw_thresholds, strict=True):
        psi = torch.einsum("bjac,jk->bkac", block_shrink(psi, torch.nn.functional.softplus(raw)), d)
    assert torch.allclose(enc(w, mask), psi, atol=1e-12)
    flat = enc.blocks(w, mask)  # (B, 6, k): entry 3 c + a is (a, c)
    assert torch.allclose(flat.reshape(4, 2, 3, 5).permute(0, 3, 2, 1), psi, atol=1e-12)


def test_factorize_code_recovers_rank_one() -> None:
    torch.manual_seed(1)
    code = torch.rand(4, 7) + 0.1
    R = torch.linalg.qr(torch.randn(4, 3, 2)).Q  # (4, 3, 2) orthonormal columns
    psi = code[:, :, None, None] * R[:, None]
    c, r = factorize_code(psi, iters=30)
    assert torch.allclose(c, code, atol=1e-4)
    assert torch.allclose(r, R, atol=1e-4)


def test_robust_onp_ignores_one_jumped_joint() -> None:
    torch.manual_seed(2)
    S = torch.randn(1, 12, 3)
    Rt = torch.linalg.qr(torch.randn(3, 3)).Q[:2].unsqueeze(0)  # (1, 2, 3)
    w = 0.8 * S @ Rt.transpose(-1, -2) + torch.tensor([0.1, -0.2])
    w_bad = w.clone()
    w_bad[0, 5] += torch.tensor([3.0, -2.0])
    R, s, _, w_hat = robust_onp(S, w_bad, torch.ones(1, 12), iters=5, c=0.1)
    good = torch.arange(12) != 5
    assert (w_hat - w)[0, good].norm(dim=-1).max() < 0.05
    assert abs(float(s) - 0.8) < 0.05
    R0, _, _, w_hat0 = robust_onp(S, w_bad, torch.ones(1, 12), iters=0)
    assert (w_hat0 - w)[0, good].norm(dim=-1).max() > 0.1


def test_robust_losses() -> None:
    e = torch.tensor([0.0, 0.05, 10.0])
    gm = robust_loss(e, "gm", 0.1)
    assert gm[2] < 0.011 and gm[0] == 0
    assert torch.allclose(robust_loss(e, "l2", 0.1), e * e)
    hub = robust_loss(e, "huber", 0.1)
    assert torch.isclose(hub[2], torch.tensor(2 * 0.1 * 10 - 0.01))
    with pytest.raises(ValueError):
        robust_loss(e, "nope", 0.1)


def test_the_module_reads_its_settings_from_the_two_configs() -> None:
    from mbw.models.nrsfm import PriorTrainingConfig

    model, training = PriorModelConfig(dims=(16, 12), bottleneck=3), PriorTrainingConfig(lr=0.1, max_steps=7)
    m = NRSfMPrior(5, model, training)
    model.bottleneck, training.lr = 99, 1.0  # a copy: later edits of the configs do not reach the module
    assert m.model_config.bottleneck == 3 and m.training_config.lr == 0.1
    assert m.encode(torch.zeros(2, 2, 5, 2), torch.ones(2, 2, 5, dtype=torch.bool)).shape == (2, 2, 3)
    optim = m.configure_optimizers()
    assert optim["optimizer"].param_groups[0]["lr"] == 0.1 and optim["lr_scheduler"]["scheduler"].T_max == 7
