"""Camera geometry in pure torch: weak-perspective camera solve (OnP), Procrustes, DLT
triangulation, Tomasi-Kanade factorisation, projection helpers and keypoint box diagonals.

Every function is batched over a leading batch dimension and takes an optional joint mask
(``True`` / weight ``> 0`` where the joint is present). Missing joints may hold NaN: they are
replaced by zeros *before* any arithmetic, so NaNs never reach results or gradients of the
present joints. Conventions:

* weak perspective: ``W ~ s * S @ R.T + t`` with ``R`` (2, 3) orthonormal rows, ``s > 0``;
* perspective: ``x ~ K (R X + t)``, pixels ``x[:2] / x[2]``.

:func:`onp_weak_perspective` and :func:`project_weak` are smooth (no SVD: the nearest
orthonormal rows come from a closed-form 2x2 polar decomposition), so a network can backprop
through the camera solve even when the two singular values coincide, which is exactly the case
for noise-free data. :func:`procrustes`, :func:`triangulate_dlt` and :func:`factorize_views`
use SVDs and are meant for evaluation and initialisation, not for training losses.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "complete_rotation",
    "factorize_views",
    "nearest_orthonormal_rows",
    "onp_weak_perspective",
    "procrustes",
    "project_weak",
    "triangulate_dlt",
    "upright_rotation",
]


# --------------------------------------------------------------------------- helpers


def _weights(x: Tensor, mask: Tensor | None) -> Tensor:
    """Float weights (..., P) from an optional mask; missing where ``x`` is not finite."""
    finite = torch.isfinite(x).all(-1)  # (..., P)
    if mask is None:
        return finite.to(x.dtype)
    m = mask.to(x.dtype) if mask.dtype == torch.bool else mask.to(x.dtype).clamp_min(0)
    return torch.where(finite, m, torch.zeros_like(m))


def _zero_missing(x: Tensor, w: Tensor) -> Tensor:
    """``x`` (..., P, D) with rows of zero weight replaced by 0 (NaN-safe for gradients)."""
    return torch.where((w > 0).unsqueeze(-1), x, torch.zeros_like(x))


def _masked_mean(x: Tensor, w: Tensor, eps: float) -> Tensor:
    """Weighted mean over joints: x (..., P, D), w (..., P) -> (..., D)."""
    return (x * w.unsqueeze(-1)).sum(-2) / (w.sum(-1, keepdim=True) + eps)


def nearest_orthonormal_rows(a: Tensor, eps: float = 1e-12) -> tuple[Tensor, Tensor]:
    """Closest matrix with orthonormal rows to ``a`` (..., 2, 3) and the mean singular value.

    This is the polar factor ``U V^T`` of the SVD ``a = U diag(sigma) V^T``, computed in closed
    form as ``(a a^T)^{-1/2} a`` with the 2x2 identity ``sqrt(M) = (M + sqrt(det M) I) /
    sqrt(tr M + 2 sqrt(det M))``, so it is differentiable also when ``sigma_1 == sigma_2``.
    Returns ``(R (..., 2, 3), s (...,))`` with ``s = (sigma_1 + sigma_2) / 2``. When ``a`` has
    rank < 2 the answer is not unique: ``R = [I | 0]`` and ``s = 1`` are returned there.
    """
    m = a @ a.transpose(-1, -2)  # (..., 2, 2) symmetric PSD
    det = (m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]).clamp_min(0)
    tr = m[..., 0, 0] + m[..., 1, 1]
    # rank < 2 (e.g. all points on one line or A = 0): R is not unique; fall back to [I | 0]
    degenerate = det <= 1e-12 * tr * tr + 1e-30  # (...,)
    m = torch.where(degenerate[..., None, None], torch.eye(2, dtype=a.dtype, device=a.device), m)
    a = torch.where(degenerate[..., None, None], torch.eye(2, 3, dtype=a.dtype, device=a.device), a)
    det = torch.where(degenerate, torch.ones_like(det), det)
    tr = torch.where(degenerate, torch.full_like(tr, 2.0), tr)
    sq_det = (det + eps).sqrt()  # sigma_1 * sigma_2
    sum_sigma = (tr + 2 * sq_det + eps).sqrt()  # sigma_1 + sigma_2
    eye = torch.eye(2, dtype=a.dtype, device=a.device)
    sqrt_m = (m + sq_det[..., None, None] * eye) / sum_sigma[..., None, None]  # (..., 2, 2)
    # inverse of a 2x2 matrix in closed form
    p, q = sqrt_m[..., 0, 0], sqrt_m[..., 0, 1]
    r_, u = sqrt_m[..., 1, 0], sqrt_m[..., 1, 1]
    det_sqrt = p * u - q * r_  # = sqrt(det M) / ... > 0 by construction
    inv = torch.stack([torch.stack([u, -q], -1), torch.stack([-r_, p], -1)], -2)
    inv = inv / det_sqrt[..., None, None]
    return inv @ a, sum_sigma / 2


def complete_rotation(r2: Tensor) -> Tensor:
    """Two orthonormal rows (..., 2, 3) -> proper rotation (..., 3, 3) (third row = r1 x r2)."""
    r3 = torch.linalg.cross(r2[..., 0, :], r2[..., 1, :], dim=-1)
    return torch.cat([r2, r3.unsqueeze(-2)], -2)


# --------------------------------------------------------------------------- projection


def project_weak(S: Tensor, R: Tensor, s: Tensor, t: Tensor) -> Tensor:
    """Weak perspective ``s * S @ R.T + t``: S (B, P, 3), R (B, 2, 3), s (B,), t (B, 2) -> (B, P, 2).

    Leading dimensions may be any (broadcastable) batch shape ``...`` instead of ``B``.
    """
    return s[..., None, None] * (S @ R.transpose(-1, -2)) + t.unsqueeze(-2)


# --------------------------------------------------------------------------- OnP


def onp_weak_perspective(
    S: Tensor, W: Tensor, mask: Tensor | None = None, eps: float = 1e-8
) -> tuple[Tensor, Tensor, Tensor]:
    """Closed-form weak-perspective camera from 3D-2D correspondences.

    S (B, P, 3) canonical 3D, W (B, P, 2) 2D, mask (B, P) bool or non-negative weights
    (default: finite joints). Returns ``R`` (B, 2, 3) with orthonormal rows, ``s`` (B,) and
    ``t`` (B, 2) such that ``W ~ s * S @ R.T + t``.

    Method: centre S and W on their masked means, solve the 2x3 linear map ``A`` by masked
    (slightly ridge-regularised) least squares, take ``R`` as the nearest orthonormal pair of
    rows (polar factor of ``A``), then the least-squares scale for that ``R`` and ``t`` from the
    means. Exact for noise-free data. Degenerate input (empty mask, all joints at one point)
    gives finite values (``R = [I | 0]`` when ``A`` has rank < 2, ``s = 0`` when empty) and finite
    gradients; there are no NaNs.
    """
    w = _weights(S, mask) * _weights(W, None)  # (B, P)
    S0, W0 = _zero_missing(S, w), _zero_missing(W, w)
    mu_s, mu_w = _masked_mean(S0, w, eps), _masked_mean(W0, w, eps)  # (B, 3), (B, 2)
    # not zero at missing joints, but every use below is weighted by w (Sw, or w in num / den)
    Sc = S0 - mu_s.unsqueeze(-2)  # (B, P, 3)
    Wc = W0 - mu_w.unsqueeze(-2)  # (B, P, 2)
    Sw = Sc * w.unsqueeze(-1)
    ss = Sc.transpose(-1, -2) @ Sw  # (B, 3, 3)
    sw = Sw.transpose(-1, -2) @ Wc  # (B, 3, 2)
    eye3 = torch.eye(3, dtype=S.dtype, device=S.device)
    ridge = eps * (ss.diagonal(dim1=-2, dim2=-1).sum(-1) + 1.0)  # (B,)
    M = ss + ridge[..., None, None] * eye3
    At, info = torch.linalg.solve_ex(M, sw)  # (B, 3, 2)
    if bool((info != 0).any()):  # the ridge lost to float rounding on a degenerate sample: least squares
        At = torch.where((info != 0)[..., None, None], torch.linalg.pinv(M) @ sw, At)
    A = At.transpose(-1, -2)  # (B, 2, 3)
    R, _ = nearest_orthonormal_rows(A, eps=eps * eps)
    proj = Sc @ R.transpose(-1, -2)  # (B, P, 2)
    num = (w.unsqueeze(-1) * proj * Wc).sum((-1, -2))
    den = (w.unsqueeze(-1) * proj * proj).sum((-1, -2))
    s = (num / (den + eps)).clamp_min(0)  # (B,)
    t = mu_w - s.unsqueeze(-1) * (mu_s.unsqueeze(-2) @ R.transpose(-1, -2)).squeeze(-2)
    return R, s, t


# --------------------------------------------------------------------------- Procrustes


def procrustes(
    X: Tensor,
    Y: Tensor,
    mask: Tensor | None = None,
    scale: bool = True,
    reflection: bool = False,
    eps: float = 1e-12,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Similarity (or rigid) alignment of X onto Y: ``Y ~ s * X @ R.T + t``.

    X, Y (B, P, D) (usually D = 3), mask (B, P) (default: joints finite in both). With
    ``reflection=False`` the rotation is proper (det +1). Returns ``(X_aligned (B, P, D),
    s (B,), R (B, D, D), t (B, D))``; ``X_aligned`` is computed for every joint of X,
    including masked ones (NaN stays NaN).
    """
    w = _weights(X, mask) * _weights(Y, None)
    X0, Y0 = _zero_missing(X, w), _zero_missing(Y, w)
    mu_x, mu_y = _masked_mean(X0, w, eps), _masked_mean(Y0, w, eps)  # (B, D)
    Xc = _zero_missing(X0 - mu_x.unsqueeze(-2), w)
    Yc = _zero_missing(Y0 - mu_y.unsqueeze(-2), w)
    H = (Xc * w.unsqueeze(-1)).transpose(-1, -2) @ Yc  # (B, D, D) = sum w x y^T
    U, sig, Vh = torch.linalg.svd(H)
    d = torch.ones_like(sig)  # (B, D)
    if not reflection:
        det = torch.linalg.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2))
        d = torch.cat([d[..., :-1], torch.where(det < 0, -1.0, 1.0).to(sig.dtype).unsqueeze(-1)], -1)
    R = Vh.transpose(-1, -2) @ (d.unsqueeze(-1) * U.transpose(-1, -2))  # (B, D, D)
    if scale:
        var_x = (w.unsqueeze(-1) * Xc * Xc).sum((-1, -2))
        s = (sig * d).sum(-1) / (var_x + eps)
    else:
        s = torch.ones_like(sig[..., 0])
    t = mu_y - s.unsqueeze(-1) * (mu_x.unsqueeze(-2) @ R.transpose(-1, -2)).squeeze(-2)
    X_aligned = s[..., None, None] * (X @ R.transpose(-1, -2)) + t.unsqueeze(-2)
    return X_aligned, s, R, t


# --------------------------------------------------------------------------- triangulation


def triangulate_dlt(W: Tensor, proj: Tensor, mask: Tensor | None = None) -> Tensor:
    """Linear (DLT) triangulation with known cameras.

    W (B, V, P, 2) pixels, proj (B, V, 3, 4) or (V, 3, 4) projection matrices ``K [R | t]``,
    mask (B, V, P) (default: finite joints). Returns X (B, P, 3); joints seen in fewer than 2
    views are NaN. Each equation row is normalised to unit length and the system is solved
    in float64 by SVD.
    """
    if W.ndim != 4 or W.shape[-1] != 2:
        raise ValueError(f"W must be (B, V, P, 2), got {tuple(W.shape)}")
    B, V, P, _ = W.shape
    if proj.ndim == 3:
        proj = proj.unsqueeze(0).expand(B, V, 3, 4)
    w = _weights(W, mask) > 0  # (B, V, P)
    Wd = _zero_missing(W, w.to(W.dtype)).double()
    Pd = proj.double()
    x, y = Wd[..., 0], Wd[..., 1]  # (B, V, P)
    p1, p2, p3 = Pd[:, :, None, 0, :], Pd[:, :, None, 1, :], Pd[:, :, None, 2, :]  # (B, V, 1, 4)
    rows = torch.stack([x[..., None] * p3 - p1, y[..., None] * p3 - p2], 2)  # (B, V, 2, P, 4)
    rows = rows / rows.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    rows = rows * w[:, :, None, :, None].double()
    A = rows.permute(0, 3, 1, 2, 4).reshape(B, P, 2 * V, 4)  # (B, P, 2V, 4)
    if 2 * V < 4:
        A = torch.cat([A, A.new_zeros(B, P, 4 - 2 * V, 4)], -2)
    _, _, Vh = torch.linalg.svd(A)
    h = Vh[..., -1, :]  # (B, P, 4)
    hw = h[..., 3:4]
    ok = (w.sum(1) >= 2) & (hw.abs().squeeze(-1) > 1e-12)  # (B, P)
    X = h[..., :3] / torch.where(ok.unsqueeze(-1), hw, torch.ones_like(hw))
    X = torch.where(ok.unsqueeze(-1), X, torch.full_like(X, float("nan")))
    return X.to(W.dtype)


# --------------------------------------------------------------------------- factorisation


def _metric_upgrade(M: Tensor, view_ok: Tensor, equal_scales: bool) -> Tensor:
    """Tomasi-Kanade metric upgrade: Q (B, 3, 3) with ``M @ Q`` scaled-orthonormal per view.

    M (B, V, 2, 3) affine cameras, view_ok (B, V). Solves for the symmetric ``L = Q Q^T`` from
    ``m1 L m1 = m2 L m2`` and ``m1 L m2 = 0`` per view (plus ``|m1|_L = |m1'|_L`` across views if
    ``equal_scales``), normalised by ``m1 L m1 = 1`` for the first valid view, in the least
    squares sense; ``L`` is then projected to positive definite.
    """
    B, V = M.shape[:2]
    iu = torch.triu_indices(3, 3)

    def coeffs(a: Tensor, b: Tensor) -> Tensor:  # a^T L b as a linear form in the 6 entries of L
        outer = a.unsqueeze(-1) * b.unsqueeze(-2)
        sym = outer + outer.transpose(-1, -2)
        c = sym[..., iu[0], iu[1]]
        diag = iu[0] == iu[1]
        return torch.where(diag, c / 2, c)  # (..., 6)

    m1, m2 = M[..., 0, :], M[..., 1, :]  # (B, V, 3)
    okf = view_ok.to(M.dtype).unsqueeze(-1)
    eqs = [okf * (coeffs(m1, m1) - coeffs(m2, m2)), okf * coeffs(m1, m2)]  # (B, V, 6) each
    first = torch.argmax(view_ok.to(torch.int64), dim=1)  # (B,) first valid view
    c_first = coeffs(m1, m1)[torch.arange(B), first]  # (B, 6)
    rhs = [torch.zeros(B, 2 * V, dtype=M.dtype, device=M.device)]
    if equal_scales:
        eqs.append(okf * (coeffs(m1, m1) - c_first.unsqueeze(1)))
        eqs.append(okf * (coeffs(m2, m2) - c_first.unsqueeze(1)))
        rhs.append(torch.zeros(B, 2 * V, dtype=M.dtype, device=M.device))
    G = torch.cat([torch.cat(eqs, 1), 10.0 * c_first.unsqueeze(1)], 1)  # (B, E, 6)
    rhs_all = torch.cat([*rhs, 10.0 * torch.ones(B, 1, dtype=M.dtype, device=M.device)], 1)
    l6 = torch.linalg.lstsq(G, rhs_all.unsqueeze(-1)).solution.squeeze(-1)  # (B, 6)
    L = M.new_zeros(B, 3, 3)
    L[:, iu[0], iu[1]] = l6
    L = L + L.transpose(-1, -2) - torch.diag_embed(L.diagonal(dim1=-2, dim2=-1))
    evals, evecs = torch.linalg.eigh(L)
    evals = evals.clamp_min(1e-9 * evals.abs().amax(-1, keepdim=True).clamp_min(1e-30))
    return evecs * evals.sqrt().unsqueeze(-2)  # Q = E sqrt(Lambda), L = Q Q^T


def factorize_views(
    W: Tensor,
    mask: Tensor | None = None,
    rank: int = 3,
    iters: int = 100,
    tol: float = 1e-7,
    equal_scales: bool | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Tomasi-Kanade weak-perspective factorisation of each frame across its views.

    W (B, V, P, 2) with one frame per batch entry, mask (B, V, P) (default: finite joints).
    For each frame the 2V x P matrix of centred coordinates is factorised at ``rank`` by SVD,
    and for ``rank == 3`` upgraded to metric (every view's two rows orthogonal and of equal
    norm). Returns ``S`` (B, P, 3) in a fixed gauge: the first valid view looks down the z
    axis with unit scale (S is in its pixels), and of the two mirror images (``z -> -z``) the
    one where the next valid view's larger depth-column entry is positive (consistent across
    frames for a fixed camera arrangement; the true mirror is still unknowable),
    ``M`` (B, V, 2, rank) cameras, ``t`` (B, V, 2) offsets and ``W_hat = M S + t``
    (B, V, P, 2).

    Missing entries are handled **iteratively**: initialised by filling them with the view's
    mean and one SVD, then alternating least squares over the present entries only (cameras
    with offsets given the shape, then the shape given the cameras), for up to ``iters``
    rounds or until the residual changes by less than ``tol`` (relative). A joint seen in fewer
    than 2 views has an undetermined depth: it is left out of the fit and is NaN in ``S`` and
    ``W_hat``. A view with no present joint in a frame is NaN in ``M``, ``t``, ``W_hat``.
    Frames with fewer than 2 views or fewer than ``rank + 1`` usable joints are all NaN.
    ``equal_scales`` (default: only when V == 2) also asks every view to share one scale.
    Two views determine the shape only up to a one-parameter relief ambiguity (a known limit
    of two orthographic views): ``W_hat`` is exact, ``S`` is one member of that family; use
    three or more views for a metric shape.
    """
    if W.ndim != 4 or W.shape[-1] != 2:
        raise ValueError(f"W must be (B, V, P, 2), got {tuple(W.shape)}")
    B, V, P, _ = W.shape
    dtype = W.dtype
    present = _weights(W, mask) > 0  # (B, V, P)
    col_ok = present.sum(1) >= 2  # (B, P) joints usable for the fit
    present = present & col_ok.unsqueeze(1)
    view_ok = present.any(-1)  # (B, V)
    frame_ok = (view_ok.sum(1) >= 2) & (col_ok.sum(1) >= rank + 1)  # (B,)
    Wd = _zero_missing(W, present.to(dtype)).double()  # (B, V, P, 2)
    pres2 = present.unsqueeze(-1).expand(B, V, P, 2)  # (B, V, P, 2)
    colw = col_ok.double()  # (B, P)
    n_col = colw.sum(-1).clamp_min(1)  # (B,)

    rank_eff = max(1, min(rank, 2 * V, P - 1))
    # initialisation: fill missing coordinates with the per-view mean, rank-r SVD
    mu0 = _masked_mean(Wd, present.double(), 1e-12)  # (B, V, 2)
    filled = torch.where(pres2, Wd, mu0.unsqueeze(-2).expand_as(Wd)) * colw[:, None, :, None]
    t0 = (filled * colw[:, None, :, None]).sum(2) / n_col[:, None, None]  # (B, V, 2)
    C = (filled - t0.unsqueeze(2)) * colw[:, None, :, None]  # (B, V, P, 2)
    U, sig, Vh = torch.linalg.svd(C.permute(0, 1, 3, 2).reshape(B, 2 * V, P), full_matrices=False)
    sq = sig[..., :rank_eff].clamp_min(0).sqrt()
    Mh = torch.cat([U[..., :rank_eff] * sq.unsqueeze(-2), t0.reshape(B, 2 * V, 1)], -1)  # (B, 2V, r+1)
    X = (sq.unsqueeze(-1) * Vh[..., :rank_eff, :]).transpose(-1, -2)  # (B, P, r)

    missing_any = bool(((~present) & col_ok.unsqueeze(1) & view_ok.unsqueeze(-1)).any())
    if missing_any:
        # alternating least squares on the present entries only (affine model W = M X + t)
        Y = Wd.permute(0, 1, 3, 2).reshape(B, 2 * V, P)  # (B, 2V, P)
        m = pres2.permute(0, 1, 3, 2).reshape(B, 2 * V, P).double()  # (B, 2V, P)
        ones = X.new_ones(B, P, 1)
        eye_m = torch.eye(rank_eff + 1, dtype=X.dtype, device=X.device)
        eye_x = torch.eye(rank_eff, dtype=X.dtype, device=X.device)
        prev = None
        for _ in range(iters):
            Xh = torch.cat([X, ones], -1)  # (B, P, r+1)
            G = torch.einsum("bip,bpk,bpl->bikl", m, Xh, Xh)  # (B, 2V, r+1, r+1)
            g = torch.einsum("bip,bpk->bik", m * Y, Xh)  # (B, 2V, r+1)
            lam = 1e-10 * G.diagonal(dim1=-2, dim2=-1).sum(-1) + 1e-12  # (B, 2V)
            Mh = torch.linalg.solve(G + lam[..., None, None] * eye_m, g.unsqueeze(-1)).squeeze(-1)
            Ma, tm = Mh[..., :rank_eff], Mh[..., rank_eff]  # (B, 2V, r), (B, 2V)
            G = torch.einsum("bip,bik,bil->bpkl", m, Ma, Ma)  # (B, P, r, r)
            g = torch.einsum("bip,bik->bpk", m * (Y - tm.unsqueeze(-1)), Ma)  # (B, P, r)
            lam = 1e-10 * G.diagonal(dim1=-2, dim2=-1).sum(-1) + 1e-12  # (B, P)
            X = torch.linalg.solve(G + lam[..., None, None] * eye_x, g.unsqueeze(-1)).squeeze(-1)
            X = X * colw.unsqueeze(-1)
            fit = Ma @ X.transpose(-1, -2) + tm.unsqueeze(-1)  # (B, 2V, P)
            err = ((fit - Y) * m).pow(2).sum().sqrt()
            if prev is not None and (prev - err).abs() <= tol * (err + Y.abs().max() * 1e-12 + 1e-30):
                break
            prev = err
    # centre the shape on the usable joints; offsets absorb the mean
    mu_x = (X * colw.unsqueeze(-1)).sum(1, keepdim=True) / n_col[:, None, None]  # (B, 1, r)
    X = (X - mu_x) * colw.unsqueeze(-1)
    Ma, tm = Mh[..., :rank_eff], Mh[..., rank_eff]
    t_ = (tm + (Ma @ mu_x.transpose(-1, -2)).squeeze(-1)).reshape(B, V, 2)  # (B, V, 2)
    Mf = Ma.reshape(B, V, 2, rank_eff)  # (B, V, 2, r)
    St = X.transpose(-1, -2)  # (B, r, P)
    if rank_eff < rank:
        Mf = torch.cat([Mf, Mf.new_zeros(B, V, 2, rank - rank_eff)], -1)
        St = torch.cat([St, St.new_zeros(B, rank - rank_eff, P)], -2)
    if rank == 3:
        if equal_scales is None:
            equal_scales = V == 2
        Q = _metric_upgrade(Mf, view_ok, equal_scales)  # (B, 3, 3)
        Mf = Mf @ Q.unsqueeze(1)
        St = torch.linalg.solve(Q, St)
        # gauge: the first valid view looks down z with unit scale
        first = torch.argmax(view_ok.to(torch.int64), dim=1)
        M0 = Mf[torch.arange(B), first]  # (B, 2, 3)
        R0, s0 = nearest_orthonormal_rows(M0)
        R0 = complete_rotation(R0)  # (B, 3, 3)
        s0 = s0.clamp_min(1e-12)
        Mf = Mf @ R0.transpose(-1, -2).unsqueeze(1) / s0[:, None, None, None]
        St = (R0 @ St) * s0[:, None, None]
        # mirror convention (z -> -z is also a solution): the next valid view's larger
        # depth-column entry is positive, so a fixed rig gets the same mirror in every frame
        ok_other = view_ok.clone()
        ok_other[torch.arange(B), first] = False
        nxt = torch.argmax(ok_other.to(torch.int64), dim=1)  # (B,)
        zc = Mf[torch.arange(B), nxt][..., 2]  # (B, 2)
        big = torch.gather(zc, 1, zc.abs().argmax(1, keepdim=True)).squeeze(1)  # (B,)
        flip = torch.where(big < 0, -1.0, 1.0).to(Mf.dtype)
        Mf = torch.cat([Mf[..., :2], Mf[..., 2:] * flip[:, None, None, None]], -1)
        St = torch.cat([St[:, :2], St[:, 2:] * flip[:, None, None]], 1)
    S = St.transpose(-1, -2)  # (B, P, r)
    W_hat = torch.einsum("bvkr,bpr->bvpk", Mf, S) + t_.unsqueeze(2)  # (B, V, P, 2)

    nan = float("nan")
    S = torch.where((col_ok & frame_ok.unsqueeze(-1)).unsqueeze(-1), S, nan)
    vok = (view_ok & frame_ok.unsqueeze(-1))  # (B, V)
    Mf = torch.where(vok[..., None, None], Mf, nan)
    t_ = torch.where(vok[..., None], t_, nan)
    W_hat = torch.where((vok.unsqueeze(-1) & col_ok.unsqueeze(1)).unsqueeze(-1), W_hat, nan)
    return S.to(dtype), Mf.to(dtype), t_.to(dtype), W_hat.to(dtype)


def upright_rotation(R: Tensor, mask: Tensor | None = None, eps: float = 1e-9) -> Tensor:
    """Per frame, the rotation ``Q`` (B, 3, 3) that turns the cameras' "up" onto +z.

    R (B, V, 2, 3) the views' weak-perspective rotations (``W ~ s * S @ R.T + t``: ``R[..., 1, :]``
    is the direction that the image's y axis, downwards, sees), ``mask`` (B, V) the views to count
    (default: all). Image up in view v is ``-R[v, 1]``; their mean over the views goes onto +z by
    the smallest rotation. ``S @ Q.T`` with cameras ``R @ Q.T`` projects as before. A frame whose
    views do not agree on a direction gets the identity. A rotation does not change a shape, so
    Procrustes-aligned errors are the same before and after.
    """
    w = torch.ones(R.shape[:2], dtype=R.dtype, device=R.device) if mask is None else mask.to(R.dtype)
    up = -(R[..., 1, :] * w.unsqueeze(-1)).sum(1)  # (B, 3)
    norm = up.norm(dim=-1, keepdim=True)
    u = up / norm.clamp_min(eps)
    z = torch.zeros_like(u)
    z[..., 2] = 1.0
    axis = torch.linalg.cross(u, z, dim=-1)  # |axis| = sin(angle)
    s, c = axis.norm(dim=-1), (u * z).sum(-1)
    # u opposite to z: half a turn about x
    x = torch.tensor([1.0, 0, 0], dtype=u.dtype, device=u.device)
    axis = torch.where((s < 1e-6).unsqueeze(-1) & (c < 0).unsqueeze(-1), x, axis)
    k = axis / axis.norm(dim=-1, keepdim=True).clamp_min(eps)
    K = torch.zeros(*k.shape[:-1], 3, 3, dtype=u.dtype, device=u.device)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - K.transpose(-1, -2)
    angle = torch.atan2(s, c)
    Q = (torch.eye(3, dtype=u.dtype, device=u.device) + torch.sin(angle)[..., None, None] * K
         + (1 - torch.cos(angle))[..., None, None] * (K @ K))  # Rodrigues: Q u = z
    return torch.where((norm < eps).unsqueeze(-1), torch.eye(3, dtype=u.dtype, device=u.device), Q)
