"""Tests for mbw.geometry: OnP, Procrustes, DLT triangulation, factorisation, projections. The
scenes' rotations and pinhole cameras are built here (Rodrigues, ``K [R | t]``), not in mbw."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor

from mbw.geometry import (
    complete_rotation,
    factorize_views,
    nearest_orthonormal_rows,
    onp_weak_perspective,
    procrustes,
    project_weak,
    triangulate_dlt,
)

torch.set_num_threads(1)
D = torch.float64


def rotation_matrix(axis_angle: Tensor) -> Tensor:
    """Rodrigues' formula: axis-angle (..., 3) -> rotation (..., 3, 3); smooth at angle 0."""
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)  # (..., 1)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    # sin(t)/t and (1 - cos(t))/t^2, with Taylor expansions near 0
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2_safe)
    x, y, z = axis_angle.unbind(-1)
    zero = torch.zeros_like(x)
    kx = torch.stack(
        [torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1),
         torch.stack([-y, x, zero], -1)], -2,
    )  # (..., 3, 3)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a.unsqueeze(-1) * kx + b.unsqueeze(-1) * (kx @ kx)


def projection_matrix(K: Tensor, R: Tensor, t: Tensor) -> Tensor:
    """``K [R | t]``: K (..., 3, 3), R (..., 3, 3), t (..., 3) -> (..., 3, 4)."""
    return K @ torch.cat([R, t.unsqueeze(-1)], -1)


def project_perspective(X: Tensor, K: Tensor, R: Tensor, t: Tensor) -> Tensor:
    """Pinhole projection: X (..., P, 3) world, K/R (..., 3, 3), t (..., 3) -> pixels (..., P, 2).

    No clamping of the depth: points behind or on the camera plane give large or
    non-finite pixels, which callers should mask by depth if that matters.
    """
    xc = X @ R.transpose(-1, -2) + t.unsqueeze(-2)  # (..., P, 3) camera coordinates
    xh = xc @ K.transpose(-1, -2)  # (..., P, 3) homogeneous pixels
    return xh[..., :2] / xh[..., 2:3]


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _weak_scene(B: int = 5, P: int = 12, seed: int = 0):
    g = _gen(seed)
    S = torch.randn(B, P, 3, generator=g, dtype=D)
    R = rotation_matrix(torch.randn(B, 3, generator=g, dtype=D))[:, :2]
    s = torch.rand(B, generator=g, dtype=D) * 50 + 20
    t = torch.randn(B, 2, generator=g, dtype=D) * 100 + 200
    return S, R, s, t, project_weak(S, R, s, t)


def test_rotation_matrix_is_proper_and_matches_known_angle() -> None:
    aa = torch.tensor([[0.0, 0.0, math.pi / 2], [0.0, 0.0, 0.0]], dtype=D)
    R = rotation_matrix(aa)
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=D)
    torch.testing.assert_close(R[0], expected)
    torch.testing.assert_close(R[1], torch.eye(3, dtype=D))
    Rr = rotation_matrix(torch.randn(20, 3, generator=_gen(1), dtype=D))
    torch.testing.assert_close(Rr @ Rr.transpose(-1, -2), torch.eye(3, dtype=D).expand(20, 3, 3))
    torch.testing.assert_close(torch.linalg.det(Rr), torch.ones(20, dtype=D))


def test_rotation_matrix_gradient_finite_at_zero() -> None:
    aa = torch.zeros(2, 3, dtype=D, requires_grad=True)
    rotation_matrix(aa).sum().backward()
    assert torch.isfinite(aa.grad).all()


def test_nearest_orthonormal_rows_matches_svd() -> None:
    A = torch.randn(10, 2, 3, generator=_gen(2), dtype=D)
    R, s = nearest_orthonormal_rows(A)
    U, sig, Vh = torch.linalg.svd(A, full_matrices=False)
    torch.testing.assert_close(R, U @ Vh)
    torch.testing.assert_close(s, sig.mean(-1))
    assert torch.linalg.det(complete_rotation(R)).sub(1).abs().max() < 1e-9


def test_nearest_orthonormal_rows_gradient_with_equal_singular_values() -> None:
    A = (3.0 * rotation_matrix(torch.tensor([[0.3, -0.2, 0.5]], dtype=D))[:, :2]).requires_grad_()
    R, s = nearest_orthonormal_rows(A)
    (R.sum() + s.sum()).backward()
    assert torch.isfinite(A.grad).all()


def test_onp_recovers_exact_camera() -> None:
    S, R, s, t, W = _weak_scene()
    Re, se, te = onp_weak_perspective(S, W)
    torch.testing.assert_close(Re, R, atol=1e-7, rtol=0)
    torch.testing.assert_close(se, s, atol=1e-6, rtol=1e-7)
    torch.testing.assert_close(te, t, atol=1e-5, rtol=1e-7)
    torch.testing.assert_close(Re @ Re.transpose(-1, -2), torch.eye(2, dtype=D).expand(5, 2, 2))


def test_onp_with_missing_joints_ignores_garbage_and_nan() -> None:
    S, R, s, t, W = _weak_scene(seed=3)
    mask = torch.ones(W.shape[:2], dtype=torch.bool)
    mask[:, :4] = False
    W = W.clone()
    W[:, 0] = float("nan")
    W[:, 1:4] = 1e6  # outliers that the mask hides
    Re, se, te = onp_weak_perspective(S, W, mask)
    torch.testing.assert_close(Re, R, atol=1e-7, rtol=0)
    torch.testing.assert_close(se, s, atol=1e-6, rtol=1e-7)
    torch.testing.assert_close(te, t, atol=1e-5, rtol=1e-7)


def test_onp_with_noise_is_close() -> None:
    S, R, s, t, W = _weak_scene(B=8, P=40, seed=4)
    Wn = W + 0.5 * torch.randn(W.shape, generator=_gen(5), dtype=D)
    Re, se, te = onp_weak_perspective(S, Wn)
    angle = torch.acos(((Re * R).sum(-1)).clamp(-1, 1))  # per-row angle error
    assert angle.max() < 0.03
    assert ((se - s).abs() / s).max() < 0.03
    resid = (project_weak(S, Re, se, te) - Wn).norm(dim=-1).mean()
    assert resid < 1.0  # about the noise level


def test_onp_float32_gradients_and_empty_mask_are_finite() -> None:
    S, R, s, t, W = _weak_scene(B=3, P=6, seed=6)
    S32 = S.float().requires_grad_()
    W32 = W.float().clone()
    mask = torch.ones(3, 6, dtype=torch.bool)
    mask[0] = False  # one frame without any joint
    W32[0] = float("nan")
    Re, se, te = onp_weak_perspective(S32, W32, mask)
    assert torch.isfinite(Re).all() and torch.isfinite(se).all() and torch.isfinite(te).all()
    torch.testing.assert_close(Re[0], torch.eye(2, 3))
    loss = ((project_weak(S32, Re, se, te) - W32.nan_to_num()) ** 2 * mask[..., None]).sum()
    loss.backward()
    assert torch.isfinite(S32.grad).all()
    # a degenerate shape (all joints at one point) stays finite too
    S0 = torch.zeros(1, 6, 3, requires_grad=True)
    Re, se, te = onp_weak_perspective(S0, W32[1:2])
    (Re.sum() + se.sum() + te.sum()).backward()
    assert torch.isfinite(S0.grad).all() and torch.isfinite(te).all()


def test_procrustes_recovers_similarity() -> None:
    g = _gen(7)
    X = torch.randn(4, 15, 3, generator=g, dtype=D)
    R = rotation_matrix(torch.randn(4, 3, generator=g, dtype=D))
    Y = 2.5 * X @ R.transpose(-1, -2) + torch.tensor([1.0, -2.0, 3.0], dtype=D)
    Xa, s, Re, t = procrustes(X, Y)
    torch.testing.assert_close(Xa, Y)
    torch.testing.assert_close(s, torch.full((4,), 2.5, dtype=D))
    torch.testing.assert_close(Re, R)
    torch.testing.assert_close(t, torch.tensor([1.0, -2.0, 3.0], dtype=D).expand(4, 3))


def test_procrustes_masked_and_no_scale() -> None:
    g = _gen(8)
    X = torch.randn(2, 10, 3, generator=g, dtype=D)
    R = rotation_matrix(torch.randn(2, 3, generator=g, dtype=D))
    Y = X @ R.transpose(-1, -2) + 1.0
    Y[:, :3] = float("nan")
    mask = torch.ones(2, 10, dtype=torch.bool)
    mask[:, 3] = False
    X2 = X.clone()
    X2[:, 3] = 100.0  # hidden by the mask
    Xa, s, Re, _ = procrustes(X2, Y, mask, scale=False)
    torch.testing.assert_close(Re, R)
    torch.testing.assert_close(s, torch.ones(2, dtype=D))
    torch.testing.assert_close(Xa[:, 4:], Y[:, 4:])


def test_procrustes_never_reflects_unless_asked() -> None:
    g = _gen(9)
    X = torch.randn(6, 12, 3, generator=g, dtype=D)
    mirror = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=D))
    Y = X @ mirror  # a pure reflection of X
    _, _, R, _ = procrustes(X, Y, reflection=False)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(6, dtype=D))
    Xa, _, R2, _ = procrustes(X, Y, reflection=True)
    torch.testing.assert_close(torch.linalg.det(R2), -torch.ones(6, dtype=D))
    torch.testing.assert_close(Xa, Y)


def _cameras(V: int, seed: int = 10):
    g = _gen(seed)
    K = torch.tensor([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]], dtype=D).expand(V, 3, 3)
    angles = torch.linspace(-0.8, 0.8, V, dtype=D)
    aa = torch.stack([0.1 * torch.randn(V, generator=g, dtype=D), angles, torch.zeros(V, dtype=D)], -1)
    R = rotation_matrix(aa)
    t = torch.tensor([0.0, 0.0, 8.0], dtype=D).expand(V, 3)
    return K, R, t


@pytest.mark.parametrize("V", [2, 3, 4])
def test_triangulate_dlt_recovers_points(V: int) -> None:
    K, R, t = _cameras(V)
    X = torch.randn(3, 9, 3, generator=_gen(11), dtype=D)
    W = project_perspective(X[:, None], K, R, t)  # (B, V, P, 2)
    Xt = triangulate_dlt(W, projection_matrix(K, R, t))
    torch.testing.assert_close(Xt, X, atol=1e-8, rtol=0)
    Xt32 = triangulate_dlt(W.float(), projection_matrix(K, R, t).float().expand(3, V, 3, 4))
    assert (Xt32.double() - X).abs().max() < 1e-3


def test_triangulate_dlt_masks_and_needs_two_views() -> None:
    K, R, t = _cameras(3)
    X = torch.randn(2, 5, 3, generator=_gen(12), dtype=D)
    W = project_perspective(X[:, None], K, R, t).clone()
    W[0, 0, 1] = float("nan")  # joint 1 seen in 2 views: fine
    W[0, 1, 2] = 5000.0  # an outlier hidden by the mask
    mask = torch.isfinite(W).all(-1)
    mask[0, 1, 2] = False
    mask[1, :2, 4] = False  # joint 4 of frame 1 seen in one view only
    Xt = triangulate_dlt(W, projection_matrix(K, R, t), mask)
    assert torch.isnan(Xt[1, 4]).all()
    ok = torch.ones(2, 5, dtype=torch.bool)
    ok[1, 4] = False
    torch.testing.assert_close(Xt[ok], X[ok], atol=1e-8, rtol=0)


def _multiview_weak(B: int, V: int, P: int, seed: int, equal_scales: bool = False):
    g = _gen(seed)
    S = torch.randn(B, P, 3, generator=g, dtype=D)
    R = rotation_matrix(torch.randn(B, V, 3, generator=g, dtype=D))[..., :2, :]
    s = torch.rand(B, V, generator=g, dtype=D) + 0.5
    if equal_scales:
        s = s[:, :1].expand(B, V)
    t = torch.randn(B, V, 2, generator=g, dtype=D) * 10
    return S, project_weak(S[:, None], R, s, t)


def _aligned_error(S_est: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """Max error after similarity alignment, the better of S_est and its mirror (per frame)."""
    flip = torch.tensor([1.0, 1.0, -1.0], dtype=S.dtype)
    a = (procrustes(S_est, S)[0] - S).abs().amax((1, 2))
    b = (procrustes(S_est * flip, S)[0] - S).abs().amax((1, 2))
    return torch.minimum(a, b)


@pytest.mark.parametrize("V", [2, 3, 4])
def test_factorize_views_reproduces_exact_rank3_data(V: int) -> None:
    # two views: cameras share one scale; the 3D is then still ambiguous (a one-parameter
    # relief family, a known limit of two orthographic views), so only V > 2 checks S
    S, W = _multiview_weak(4, V, 10, seed=13 + V, equal_scales=V == 2)
    S_est, M, t, W_hat = factorize_views(W)
    torch.testing.assert_close(W_hat, W, atol=1e-8, rtol=0)
    MMt = M @ M.transpose(-1, -2)  # every view: scaled orthonormal rows
    torch.testing.assert_close(MMt[..., 0, 1], torch.zeros(4, V, dtype=D), atol=1e-7, rtol=0)
    torch.testing.assert_close(MMt[..., 0, 0], MMt[..., 1, 1], atol=1e-7, rtol=0)
    if V > 2:
        assert _aligned_error(S_est, S).max() < 1e-6
    torch.testing.assert_close(M[:, 0], torch.eye(2, 3, dtype=D).expand(4, 2, 3), atol=1e-8, rtol=0)


def test_factorize_views_with_missing_joints() -> None:
    S, W = _multiview_weak(4, 3, 12, seed=20)
    Wm = W.clone()
    Wm[:, 0, :2] = float("nan")
    Wm[:, 1, 5] = float("nan")
    Wm[:, 1:, 7] = float("nan")  # joint 7 in one view only: undetermined
    S_est, M, t, W_hat = factorize_views(Wm)
    keep = torch.ones(12, dtype=torch.bool)
    keep[7] = False
    assert torch.isnan(S_est[:, 7]).all() and torch.isnan(W_hat[:, :, 7]).all()
    torch.testing.assert_close(W_hat[:, :, keep], W[:, :, keep], atol=1e-6, rtol=0)
    assert _aligned_error(S_est[:, keep], S[:, keep]).max() < 1e-5


def test_factorize_views_missing_view_and_bad_frame() -> None:
    S, W = _multiview_weak(2, 3, 8, seed=21)
    W = W.clone()
    W[0, 2] = float("nan")  # frame 0: view 2 missing entirely
    W[1, 1:] = float("nan")  # frame 1: one view only -> nothing can be factorised
    S_est, M, t, W_hat = factorize_views(W)
    assert torch.isnan(M[0, 2]).all() and torch.isnan(t[0, 2]).all()
    assert torch.isfinite(S_est[0]).all()
    torch.testing.assert_close(W_hat[0, :2], W[0, :2], atol=1e-8, rtol=0)
    assert torch.isnan(S_est[1]).all()


def test_project_perspective_known_point() -> None:
    K = torch.tensor([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    X = torch.tensor([[[1.0, 2.0, 3.0]]])
    uv = project_perspective(X, K, torch.eye(3), torch.tensor([0.0, 0.0, 2.0]))
    torch.testing.assert_close(uv, torch.tensor([[[50 + 100 / 5, 40 + 200 / 5]]]))


def test_factorize_views_same_mirror_for_a_fixed_rig() -> None:
    g = _gen(22)
    B, V, P = 8, 3, 10
    S = torch.randn(B, P, 3, generator=g, dtype=D)
    R = rotation_matrix(torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.9, 0.0], [-0.1, -0.7, 0.1]], dtype=D))
    W = project_weak(S[:, None], R[None, :, :2], torch.ones(B, V, dtype=D), torch.zeros(B, V, 2, dtype=D))
    S_est = factorize_views(W)[0]
    flip = torch.tensor([1.0, 1.0, -1.0], dtype=D)
    a = (procrustes(S_est, S)[0] - S).abs().amax((1, 2))
    b = (procrustes(S_est * flip, S)[0] - S).abs().amax((1, 2))
    assert (a < 1e-6).all() or (b < 1e-6).all()  # one mirror for every frame


def test_onp_gradcheck() -> None:
    S, R, s, t, W = _weak_scene(B=2, P=6, seed=23)
    W = W + torch.randn(W.shape, generator=_gen(24), dtype=D)
    mask = torch.ones(2, 6, dtype=torch.bool)
    mask[1, 0] = False

    def f(S_: torch.Tensor) -> torch.Tensor:
        R_, s_, t_ = onp_weak_perspective(S_, W, mask)
        return project_weak(S_, R_, s_, t_)

    assert torch.autograd.gradcheck(f, (S.clone().requires_grad_(),), eps=1e-6, atol=1e-4)


def test_onp_survives_two_joints_whose_ridge_is_lost_to_float_rounding():
    # two joints make a rank-1 system; at this scale the ridge is below float32's resolution and
    # torch.linalg.solve used to raise "the input matrix is singular" (the human demo, iteration 0)
    from mbw.geometry import onp_weak_perspective

    S = torch.zeros(1, 5, 3)
    S[0, :2] = torch.tensor([[1.0, 2.0, 3.0], [2.0, 4.0, 6.1]]) * 100.0
    W = torch.tensor([[[10.0, 20.0], [30.0, 45.0], [0, 0], [0, 0], [0, 0]]])
    mask = torch.zeros(1, 5)
    mask[0, :2] = 1
    R, s, t = onp_weak_perspective(S, W, mask)
    assert torch.isfinite(R).all() and torch.isfinite(s).all() and torch.isfinite(t).all()


def test_upright_rotation_turns_the_cameras_up_onto_z() -> None:
    from mbw.geometry import upright_rotation

    def upright(S, R):
        Q = upright_rotation(R)
        R_up = R @ Q.transpose(-1, -2).unsqueeze(1)
        S_up = S @ Q.transpose(-1, -2)  # the same projections
        assert torch.allclose(torch.einsum("bvij,bpj->bvpi", R_up, S_up), torch.einsum("bvij,bpj->bvpi", R, S))
        return S_up

    g = torch.Generator().manual_seed(3)
    B, V, P = 6, 3, 9
    S_world = torch.randn(B, P, 3, generator=g, dtype=D)
    az = torch.rand(B, V, generator=g, dtype=D) * 2 * math.pi
    zero = torch.zeros_like(az)
    # level cameras: image x horizontal, image y (downwards) along -z
    R_world = torch.stack([torch.stack([-torch.sin(az), torch.cos(az), zero], -1),
                           torch.stack([zero, zero, -torch.ones_like(az)], -1)], -2)  # (B, V, 2, 3)
    G = rotation_matrix(torch.randn(B, 3, generator=g, dtype=D))  # the prior's canonical frame per frame
    S_can = S_world @ G.transpose(-1, -2)
    R_can = R_world @ G.transpose(-1, -2).unsqueeze(1)
    proj = "bvij,bpj->bvpi"
    assert torch.allclose(torch.einsum(proj, R_can, S_can), torch.einsum(proj, R_world, S_world))
    out = upright(S_can, R_can)
    # up to a turn about z: heights and distances as in the world
    assert torch.allclose(out[..., 2], S_world[..., 2], atol=1e-9)
    assert torch.allclose(torch.cdist(out, out), torch.cdist(S_world, S_world), atol=1e-9)
    # already upright, or upside down: left upright
    assert torch.allclose(upright(S_world, R_world), S_world, atol=1e-12)
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=D))
    assert torch.allclose(upright(S_world @ flip, R_world @ flip)[..., 2], S_world[..., 2], atol=1e-9)
