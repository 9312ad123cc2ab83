"""Linear low-rank multi-view NRSfM: every frame's 3D is a mean shape plus K basis shapes.

``S_n = S_0 + sum_k c_nk B_k`` (a rank-3K shape space in the Bregler/Torresani sense), each
view of each frame sees ``S_n`` through its own weak-perspective camera (solved in closed form
by :func:`~mbw.geometry.onp_weak_perspective`), and the mean, basis and per-frame codes are fitted
to every sample's 2D by Adam on a robust reprojection loss. The views of one frame share its
shape, so two or more views pin the depth down; the shared low-rank space ties the frames
together. This is the linear baseline the learned prior (:mod:`mbw.models.nrsfm`) is measured
against in ``python -m benchmarks.nrsfm`` (as an initialisation or a distillation target of the prior it
does not beat the prior's own training: docs/benchmarks.md, "Candidates").

The mean shape starts from per-frame Tomasi-Kanade factorisations (frames with 2+ views),
aligned by Procrustes (mirror allowed) and averaged; the basis starts small and random.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mbw.geometry import factorize_views, onp_weak_perspective, procrustes, project_weak

__all__ = ["LowRankShapes", "low_rank_nrsfm", "mean_shape_from_views"]


@dataclass
class LowRankShapes:
    """A fitted low-rank shape space for N frames, V views, P joints, K basis shapes."""

    S: np.ndarray  # (N, P, 3) per-frame 3D (normalised units, centred); NaN for frames without views
    mean: np.ndarray  # (P, 3)
    basis: np.ndarray  # (K, P, 3)
    code: np.ndarray  # (N, K)
    W_hat: np.ndarray  # (N, V, P, 2) reprojection, pixels (NaN for views without joints)
    R: np.ndarray  # (N, V, 2, 3) camera rows
    s: np.ndarray  # (N, V) scale, pixels per shape unit
    t: np.ndarray  # (N, V, 2) offset, pixels


def _normalise(W: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    m = mask.to(W.dtype).unsqueeze(-1)
    W0 = torch.where(mask.unsqueeze(-1), W, torch.zeros_like(W))
    n = m.sum(-2).clamp_min(1.0)
    c = (W0 * m).sum(-2) / n
    d = (W0 - c.unsqueeze(-2)) * m
    s = ((d * d).sum((-1, -2)) / n.squeeze(-1)).sqrt()
    s = torch.where(s > 1e-9, s, torch.ones_like(s))
    return d / s[..., None, None], c, s


def mean_shape_from_views(W: np.ndarray, frames: np.ndarray | None = None, rounds: int = 3) -> np.ndarray | None:
    """A mean 3D shape (P, 3) (unit RMS radius) from per-frame Tomasi-Kanade shapes of the
    frames (default: all) that have 2+ views with all joints, aligned by Procrustes to their
    running mean (mirror allowed, so per-frame mirror choices do not cancel) and averaged.
    None when no frame qualifies."""
    W = np.asarray(W, np.float64)
    if frames is not None:
        W = W[frames]
    full = np.isfinite(W).all(-1).all(-1)  # (N, V)
    use = full.sum(1) >= 2
    if use.sum() == 0 or W.shape[1] < 2:
        return None
    Wf = np.where(full[..., None, None], W, np.nan)[use]
    S = factorize_views(torch.as_tensor(Wf), rank=3)[0].numpy()
    S = S[np.isfinite(S).all((-1, -2))]
    if len(S) == 0:
        return None
    S = S - S.mean(1, keepdims=True)
    S = S / np.sqrt((S ** 2).sum(-1).mean(-1))[:, None, None]
    ref = S[0]
    St = torch.as_tensor(S)
    for _ in range(rounds):
        al = procrustes(St, torch.as_tensor(ref).expand_as(St), reflection=True)[0].numpy()
        ref = al.mean(0)
        ref = ref / np.sqrt((ref ** 2).sum(-1).mean())
    return ref


def low_rank_nrsfm(W: np.ndarray, num_basis: int = 3, steps: int = 500, lr: float = 0.02,
                   loss: str = "huber", scale: float = 0.05, seed: int = 0,
                   init_mean: np.ndarray | None = None) -> LowRankShapes:
    """Fit a rank-3K shape space to every sample of ``W`` (N, V, P, 2) (NaN where missing).

    ``num_basis`` = K; ``loss`` 'huber', 'gm' (Geman-McClure, for candidates with outliers) or
    'l2' on per-joint residual norms in units of each sample's RMS radius, scale ``scale``.
    Deterministic by ``seed``; runs in float64 on the current torch threads.
    """
    from mbw.models.nrsfm import robust_loss

    W = np.asarray(W, np.float64)
    N, V, P, _ = W.shape
    Wt = torch.as_tensor(W)
    mask = torch.isfinite(Wt).all(-1)  # (N, V, P)
    w, c, s = _normalise(Wt, mask)
    m = mask.to(w.dtype)
    gen = torch.Generator().manual_seed(int(seed))
    mean0 = init_mean if init_mean is not None else mean_shape_from_views(W)
    if mean0 is None:
        mean0 = torch.randn(P, 3, generator=gen, dtype=torch.float64).numpy()
    mean = torch.tensor(np.asarray(mean0, np.float64), requires_grad=True)
    basis = (0.02 * torch.randn(num_basis, P, 3, generator=gen, dtype=torch.float64)).requires_grad_(True)
    code = torch.zeros(N, num_basis, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([mean, basis, code], lr=lr)

    def shapes() -> torch.Tensor:
        S = mean + torch.einsum("nk,kpd->npd", code, basis)
        return S - S.mean(-2, keepdim=True)

    def cameras(S: torch.Tensor) -> tuple[torch.Tensor, ...]:
        Sv = S.unsqueeze(1).expand(N, V, P, 3).reshape(N * V, P, 3)
        R, sc, t = onp_weak_perspective(Sv, w.reshape(N * V, P, 2), m.reshape(N * V, P))
        return R, sc, t, project_weak(Sv, R, sc, t).reshape(N, V, P, 2)

    denom = m.sum().clamp_min(1.0)
    for _ in range(int(steps)):
        S = shapes()
        w_hat = cameras(S)[3]
        err = (w_hat - w).norm(dim=-1)
        fit = (robust_loss(err, loss, scale) * m).sum() / denom
        reg = 1e-4 * ((basis ** 2).sum() + (code ** 2).mean())
        opt.zero_grad()
        (fit + reg).backward()
        opt.step()
    with torch.no_grad():
        S = shapes()
        R, sc, t, w_hat = cameras(S)
        W_hat = w_hat * s[..., None, None] + c.unsqueeze(-2)
        view_ok = mask.any(-1)
        W_hat = torch.where(view_ok[..., None, None], W_hat, torch.nan)
        R = torch.where(view_ok[..., None, None], R.reshape(N, V, 2, 3), torch.nan)
        s_px = torch.where(view_ok, sc.reshape(N, V) * s, torch.nan)
        t_px = torch.where(view_ok[..., None], t.reshape(N, V, 2) * s.unsqueeze(-1) + c, torch.nan)
        S = torch.where(view_ok.any(1)[:, None, None], S, torch.nan)
    return LowRankShapes(S=S.numpy(), mean=mean.detach().numpy(), basis=basis.detach().numpy(),
                         code=code.detach().numpy(), W_hat=W_hat.numpy(), R=R.numpy(), s=s_px.numpy(),
                         t=t_px.numpy())
