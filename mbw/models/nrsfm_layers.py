"""Building blocks of the multi-view NRSfM shape prior: input normalisation, block-sparse
coding encoder, rotation factorisation at the bottleneck, code pooling over views, the 3D
decoder and a robust (IRLS) weak-perspective camera solve.

The encoder follows the hierarchical block-sparse coding of Deep NRSfM (Kong & Lucey): the
first layer maps the 2D shape ``w`` (P, 2) through a dictionary ``D1`` (P, 3, k1) to ``k1``
blocks of size 3x2, ``Psi1[k] = sum_p D1[p, :, k] w[p, :]``; deeper layers combine blocks with
scalar weights (``D_i kron I_3``). The non-linearity is a *block* soft threshold (the proximal
operator of the group lasso): each 3x2 block is shrunk by its Frobenius norm. Because every
step acts on the 2-column side only through linear maps and Frobenius norms, the encoder is
exactly equivariant to camera roll (and to an image mirror): ``w @ Q`` gives ``Psi @ Q`` for any
2x2 orthogonal ``Q``, so the code that the factorisation extracts is invariant to it by
construction (no roll augmentation is needed). At the bottleneck the blocks
``Psi_n ~ psi kron R`` are factorised into the unrotated code ``psi`` (k_n,) and the camera part
``R`` (3, 2) by a few power iterations on the k_n x k_n Gram matrix, started from the all-ones
vector, which also fixes the sign ambiguity (``psi . 1 > 0``) the same way in every view.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from mbw.geometry import onp_weak_perspective, project_weak

__all__ = [
    "BlockSparseEncoder",
    "ShapeDecoder",
    "denormalize_2d",
    "factorize_code",
    "normalize_2d",
    "pool_views",
    "robust_onp",
    "robust_weights",
]


# --------------------------------------------------------------------------- normalisation


def normalize_2d(W: Tensor, mask: Tensor, eps: float = 1e-8) -> tuple[Tensor, Tensor, Tensor]:
    """Centre and scale each sample: W (..., P, 2) pixels (NaN allowed where ``mask`` is False),
    mask (..., P) bool. Returns ``(w (..., P, 2), centre (..., 2), scale (...,))`` with ``w`` zero
    at missing joints, masked mean 0 and masked RMS distance 1; ``W = w * scale + centre``.
    Samples without joints get centre 0 and scale 1."""
    m = mask.to(W.dtype).unsqueeze(-1)  # (..., P, 1)
    W0 = torch.where(mask.unsqueeze(-1), W, torch.zeros_like(W))
    n = m.sum(-2).clamp_min(1.0)  # (..., 1)
    centre = (W0 * m).sum(-2) / n  # (..., 2)
    d = (W0 - centre.unsqueeze(-2)) * m
    scale = ((d * d).sum((-1, -2)) / n.squeeze(-1)).sqrt()  # (...,)
    scale = torch.where(scale > eps, scale, torch.ones_like(scale))
    w = d / scale[..., None, None]
    return w, centre, scale


def denormalize_2d(w: Tensor, centre: Tensor, scale: Tensor) -> Tensor:
    """Inverse of :func:`normalize_2d`: w (..., P, 2) -> pixels (..., P, 2)."""
    return w * scale[..., None, None] + centre.unsqueeze(-2)


# --------------------------------------------------------------------------- encoder


class BlockSparseEncoder(nn.Module):
    """Per-view encoder: 2D shape (P, 2) + joint mask -> bottleneck blocks (k_n, 3, 2).

    ``dims`` = (k1, ..., k_n) dictionary sizes. Missing joints are zero-filled; the mask enters
    through a positive, rotation-invariant gain per first-layer block (so equivariance to roll
    is kept) computed from the mask pattern.
    """

    def __init__(self, num_joints: int, dims: Sequence[int]) -> None:
        super().__init__()
        dims = [int(d) for d in dims]
        if not dims or min(dims) < 1:
            raise ValueError(f"dictionary sizes must be positive, got {dims}")
        self.num_joints, self.dims = num_joints, dims
        self.d1 = nn.Parameter(torch.randn(num_joints, 3, dims[0]) / (3 * num_joints) ** 0.5)
        self.mask_gain = nn.Linear(num_joints, dims[0])
        nn.init.zeros_(self.mask_gain.weight)
        nn.init.zeros_(self.mask_gain.bias)
        self.dicts = nn.ParameterList(
            [nn.Parameter(torch.randn(a, b) / a**0.5) for a, b in zip(dims[:-1], dims[1:], strict=True)]
        )
        # thresholds through softplus, initialised small
        self.raw_thresholds = nn.ParameterList([nn.Parameter(torch.full((d,), -4.0)) for d in dims[:-1]])

    def forward(self, w: Tensor, mask: Tensor) -> Tensor:
        """w (B, P, 2) normalised (zero where missing), mask (B, P) bool -> (B, k_n, 3, 2)."""
        B, k = w.shape[0], self.dims[-1]
        return self.blocks(w, mask).reshape(B, 2, 3, k).permute(0, 3, 2, 1)

    def blocks(self, w: Tensor, mask: Tensor) -> Tensor:
        """The bottleneck blocks as (B, 6, k_n): entry ``[b, 3 c + a, k]`` is block k's (a, c).

        Same as :meth:`forward` in the layout the layers compute in: every dictionary layer
        is then one plain matrix product over (B * 6, k_i) and a block's norm a sum over dim 1
        (no permuted copies of the blocks around batched products)."""
        B, P, _ = w.shape
        m = mask.to(w.dtype)
        x = (w * m.unsqueeze(-1)).transpose(1, 2).reshape(B * 2, P)
        psi = (x @ self.d1.reshape(P, -1)).reshape(B, 6, -1)  # (B, 6, k1)
        gain = torch.exp(self.mask_gain(1.0 - m).clamp(-5, 5))  # (B, k1): 1 when all present
        psi = psi * gain.unsqueeze(1)
        for d, raw in zip(self.dicts, self.raw_thresholds, strict=True):
            norm = (psi * psi).sum(1).add(1e-9).sqrt()  # (B, k_i)
            psi = psi * (torch.relu(norm - nn.functional.softplus(raw)) / norm).unsqueeze(1)
            psi = psi @ d  # (B, 6, k_{i+1})
        return psi


def factorize_code(psi: Tensor, iters: int = 12, eps: float = 1e-9) -> tuple[Tensor, Tensor]:
    """Rotation factorisation ``psi (B, K, 3, 2) ~ code kron R``.

    Returns ``(code (B, K), R (B, 3, 2))`` from the leading singular pair of the K x 6 block
    matrix, computed by power iteration on its Gram matrix from the all-ones start (so the
    sign is fixed by ``code . 1 > 0``); ``R`` is scaled to Frobenius norm sqrt(2) (two unit
    columns when the blocks are exactly rank one).
    """
    B, K = psi.shape[:2]
    M = psi.reshape(B, K, 6)
    G = M @ M.transpose(-1, -2)  # (B, K, K)
    u = torch.full((B, K, 1), K**-0.5, dtype=psi.dtype, device=psi.device)
    for _ in range(iters):
        u = G @ u
        u = u / (u.norm(dim=-2, keepdim=True) + eps)
    sigma2 = (u.transpose(-1, -2) @ G @ u).squeeze(-1).squeeze(-1).clamp_min(0)  # (B,)
    sigma = (sigma2 + eps).sqrt()
    code = u.squeeze(-1) * (sigma / 2**0.5).unsqueeze(-1)  # (B, K)
    r = (M.transpose(-1, -2) @ u).squeeze(-1) / sigma.unsqueeze(-1) * 2**0.5  # (B, 6)
    return code, r.reshape(B, 3, 2)


def pool_views(code: Tensor, view_weight: Tensor, eps: float = 1e-9) -> Tensor:
    """Weighted mean of per-view codes over the views that are present.

    code (B, V, K), view_weight (B, V) (0 for a missing view) -> (B, K). A missing view does
    not pull the result towards zero; a frame without any view gets the zero code.
    """
    w = view_weight.to(code.dtype).unsqueeze(-1)  # (B, V, 1)
    return (code * w).sum(1) / (w.sum(1) + eps)


# --------------------------------------------------------------------------- decoder


class ShapeDecoder(nn.Module):
    """Code (k_n,) -> canonical 3D shape (P, 3) through the mirrored dictionary sizes
    (k_n -> ... -> k1 -> 3P), with ReLU (non-negative sparse codes) between layers, centred.
    (A linear rank-3K last map or unit-radius shapes do not beat it on both the 3D and the outlier
    ranking: docs/benchmarks.md, "Candidates".)"""

    def __init__(self, num_joints: int, dims: Sequence[int]) -> None:
        super().__init__()
        dims = [int(d) for d in dims]
        rev = dims[::-1]
        layers: list[nn.Module] = []
        for a, b in zip(rev[:-1], rev[1:], strict=True):
            layers += [nn.Linear(a, b), nn.ReLU()]
        self.hidden = nn.Sequential(*layers)
        self.d1 = nn.Linear(rev[-1], 3 * num_joints)
        self.num_joints = num_joints

    def forward(self, code: Tensor) -> Tensor:
        """code (B, k_n) -> S (B, P, 3)."""
        S = self.d1(self.hidden(code)).reshape(-1, self.num_joints, 3)
        return S - S.mean(-2, keepdim=True)


# --------------------------------------------------------------------------- robust camera


def robust_weights(err: Tensor, c: float, kind: str = "gm") -> Tensor:
    """IRLS weights for residual norms ``err`` (...) with scale ``c``: Geman-McClure
    (``kind='gm'``: ``(c^2 / (c^2 + e^2))^2``), Huber (``'huber'``) or ones (``'l2'``)."""
    if kind == "l2":
        return torch.ones_like(err)
    if kind == "huber":
        return torch.where(err <= c, torch.ones_like(err), c / err.clamp_min(1e-12))
    if kind == "gm":
        c2 = c * c
        return (c2 / (c2 + err * err)) ** 2
    raise ValueError(f"unknown robust kind {kind!r} (use 'gm', 'huber' or 'l2')")


def robust_onp(
    S: Tensor, w: Tensor, weight: Tensor, iters: int = 0, c: float = 0.1, kind: str = "gm"
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Weak-perspective camera per view with optional IRLS re-weighting of the joints.

    S (B, P, 3), w (B, P, 2) normalised 2D, weight (B, P) >= 0 (0 where missing). Returns
    ``(R (B, 2, 3), s (B,), t (B, 2), w_hat (B, P, 2))``. ``iters`` IRLS rounds down-weight
    joints whose residual is large compared with ``c`` (normalised units) so that one jumped
    joint does not drag the camera.
    """
    wt = weight
    R, s, t = onp_weak_perspective(S, w, wt)
    for _ in range(iters):
        w_hat = project_weak(S, R, s, t)
        err = (w_hat - w).norm(dim=-1)  # (B, P)
        wt = weight * robust_weights(err.detach(), c, kind)
        R, s, t = onp_weak_perspective(S, w, wt)
    return R, s, t, project_weak(S, R, s, t)
