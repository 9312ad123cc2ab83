"""Virtual cameras that film the subject from around it: handheld phones or static tripods.

Each camera stands on a circle around the arena, 30-90 degrees in azimuth from its neighbour.
A handheld camera loosely tracks the subject's centroid: its position drifts slowly (the person
shifts their weight) and shakes a little every frame; its orientation follows the target with
lag, a slow roll and a per-frame jitter. A static camera stands still on a tripod, aimed at the
middle of the arena. Where a rig sets a lens distortion range, each camera gets radial and
tangential coefficients (OpenCV's ``k1, k2, p1, p2, k3``) and pixels are distorted by
:func:`distort`. Conventions (OpenCV): world -> camera ``x_cam = R X + t``, undistorted pixel
``K x_cam / z``; the world is z-up, the camera's y axis points down the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mbw.synth.motion import smooth_noise


@dataclass(frozen=True)
class CameraRig:
    """Where the cameras of a category stand and what lenses they have (ranges are drawn per
    camera): ``distance`` and ``height`` in metres, ``focal`` in image widths, ``aim_height``
    the height (metres) the cameras aim at, ``k1`` the radial distortion range (0 = pinhole)."""

    distance: tuple[float, float] = (3.0, 3.5)
    height: tuple[float, float] = (1.25, 1.55)
    focal: tuple[float, float] = (1.2, 1.4)
    aim_height: float = 0.4
    k1: tuple[float, float] = (0.0, 0.0)


def _intrinsics(rng: np.random.Generator, size: tuple[int, int], focal: tuple[float, float]) -> np.ndarray:
    width, height = size
    f = width * rng.uniform(*focal)
    return np.array([[f, 0.0, width / 2.0 + rng.uniform(-0.02, 0.02) * width],
                     [0.0, f, height / 2.0 + rng.uniform(-0.02, 0.02) * height], [0.0, 0.0, 1.0]])


def lens_distortion(views: int, rig: CameraRig, rng: np.random.Generator) -> np.ndarray:
    """(V, 5) OpenCV distortion coefficients ``k1, k2, p1, p2, k3`` (zeros for a pinhole rig):
    barrel or pincushion ``k1`` from the rig's range, a small ``k2`` of the opposite sign and
    tangential terms of a slightly decentred lens."""
    dist = np.zeros((views, 5))
    if rig.k1 == (0.0, 0.0):
        return dist
    for v in range(views):
        k1 = rng.uniform(*rig.k1)
        dist[v] = [k1, -0.3 * k1 * rng.uniform(0.5, 1.0), *rng.uniform(-1e-3, 1e-3, 2), 0.0]
    return dist


def distort(uv: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Distorted pixels (..., P, 2) of undistorted pixels ``uv`` (..., P, 2) through intrinsics
    K (..., 3, 3) and coefficients ``dist`` (..., 5) (``k1, k2, p1, p2, k3``, as OpenCV)."""
    f = np.stack([K[..., 0, 0], K[..., 1, 1]], -1)[..., None, :]
    c = np.stack([K[..., 0, 2], K[..., 1, 2]], -1)[..., None, :]
    x = (uv - c) / f
    k1, k2, p1, p2, k3 = (dist[..., i, None] for i in range(5))
    xx, yy = x[..., 0], x[..., 1]
    r2 = xx * xx + yy * yy
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xx * radial + 2.0 * p1 * xx * yy + p2 * (r2 + 2.0 * xx * xx)
    yd = yy * radial + p1 * (r2 + 2.0 * yy * yy) + 2.0 * p2 * xx * yy
    return np.stack([xd, yd], -1) * f + c


def undistort(uv: np.ndarray, K: np.ndarray, dist: np.ndarray, iters: int = 20) -> np.ndarray:
    """Inverse of :func:`distort` (fixed-point iteration, exact to well below a pixel for the
    distortions of :func:`lens_distortion`); same shapes."""
    out = uv.astype(np.float64).copy()
    for _ in range(iters):
        out = out + (uv - distort(out, K, dist))
    return out


def look_at(center: np.ndarray, target: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """World -> camera rotations (N, 3, 3) for cameras at ``center`` (N,3) looking at
    ``target`` (N,3) with the world z axis up, then rolled by ``roll`` (N,) radians."""
    fwd = target - center
    fwd /= np.linalg.norm(fwd, axis=-1, keepdims=True)
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), fwd.shape)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right, axis=-1, keepdims=True)
    down = np.cross(fwd, right)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right, down = c * right + s * down, -s * right + c * down
    return np.stack([right, down, fwd], -2)


def _small_rotation(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vectors (N,3) -> rotation matrices (N,3,3)."""
    theta = np.linalg.norm(w, axis=-1)[:, None, None]
    k = w / np.maximum(theta[..., 0], 1e-12)
    kx = np.zeros((len(w), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx = kx - kx.transpose(0, 2, 1)
    eye = np.eye(3)[None]
    return eye + np.sin(theta) * kx + (1.0 - np.cos(theta)) * kx @ kx


def _lag(x: np.ndarray, fps: float, seconds: float) -> np.ndarray:
    """Exponential smoothing along axis 0 (a camera operator that follows with lag)."""
    alpha = 1.0 - np.exp(-1.0 / (fps * seconds))
    out = np.empty_like(x)
    out[0] = x[0]
    for i in range(1, len(x)):
        out[i] = out[i - 1] + alpha * (x[i] - out[i - 1])
    return out


def camera_azimuths(views: int, rng: np.random.Generator) -> np.ndarray:
    """(V,) azimuths in radians: a random start, then gaps of 38-82 degrees (narrower for
    many views so that they fit around the circle). With the +-3 degree drift of
    :func:`handheld_cameras` neighbours stay 30-90 degrees apart."""
    hi = min(82.0, 340.0 / max(views - 1, 1))
    gaps = rng.uniform(38.0, max(hi, 38.0), max(views - 1, 0))
    return np.deg2rad(rng.uniform(0.0, 360.0) + np.concatenate([[0.0], np.cumsum(gaps)]))


def handheld_cameras(target: np.ndarray, views: int, size: tuple[int, int],
                     rng: np.random.Generator, fps: float = 30.0, rig: CameraRig | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intrinsics and per-frame extrinsics of ``views`` handheld cameras tracking ``target``.

    Args:
        target: (N, 3) the point to film (the animal's centroid), world metres.
        views: number of cameras V.
        size: (width, height) of the images in pixels.
        rng: the random generator (the result is deterministic given it).
        fps: frame rate, for the time scales of drift and shake.
        rig: distances, heights and focal lengths (default: the quadruped's phones).

    Returns:
        K (V, 3, 3), R (N, V, 3, 3), t (N, V, 3) with ``x_cam = R X + t``, and the camera
        centres (N, V, 3).
    """
    rig = rig or CameraRig()
    n = len(target)
    tt = np.arange(n) / fps
    az = camera_azimuths(views, rng)
    K = np.zeros((views, 3, 3))
    R = np.zeros((n, views, 3, 3))
    tr = np.zeros((n, views, 3))
    centers = np.zeros((n, views, 3))
    for v in range(views):
        K[v] = _intrinsics(rng, size, rig.focal)
        # Where the person stands: slow drift in azimuth, distance and height; breathing; shake.
        a = az[v] + np.deg2rad(3.0) * np.tanh(smooth_noise(rng, tt, (0.01, 0.06)))
        dist = rng.uniform(*rig.distance) + 0.15 * smooth_noise(rng, tt, (0.01, 0.06))
        h = rng.uniform(*rig.height) + 0.05 * smooth_noise(rng, tt, (0.02, 0.1)) \
            + 0.006 * np.sin(2 * np.pi * rng.uniform(0.2, 0.3) * tt + rng.uniform(0, 6.3))
        c = np.stack([dist * np.cos(a), dist * np.sin(a), h], -1)
        c += 0.008 * np.stack([smooth_noise(rng, tt, (0.8, 3.0)) for _ in range(3)], -1)
        c += rng.normal(0.0, 0.0015, c.shape)
        # Where they aim: the target followed with lag, a slowly wandering offset, roll.
        aim = _lag(target, fps, rng.uniform(0.3, 0.7))
        aim = aim + 0.12 * np.stack([smooth_noise(rng, tt, (0.02, 0.15)) for _ in range(3)], -1)
        roll = np.deg2rad(rng.uniform(-3.0, 3.0) + 1.0 * smooth_noise(rng, tt, (0.02, 0.1)))
        r = look_at(c, aim, roll)
        # Hand shake: a smooth tremor plus a little white jitter (radians, camera axes).
        shake = np.deg2rad(0.25) * np.stack([smooth_noise(rng, tt, (2.0, 6.0)) for _ in range(3)], -1)
        shake += rng.normal(0.0, np.deg2rad(0.06), shake.shape)
        r = _small_rotation(shake) @ r
        R[:, v] = r
        tr[:, v] = -np.einsum("nij,nj->ni", r, c)
        centers[:, v] = c
    return K, R, tr, centers


def static_cameras(target: np.ndarray, views: int, size: tuple[int, int],
                   rng: np.random.Generator, rig: CameraRig
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intrinsics and extrinsics of ``views`` cameras on tripods, aimed at the mean of
    ``target`` (N, 3) (at the rig's aim height, a little off centre). Same returns as
    :func:`handheld_cameras`; R and t are the same for every frame."""
    n = len(target)
    az = camera_azimuths(views, rng)
    middle = target.mean(0)
    K = np.zeros((views, 3, 3))
    R = np.zeros((n, views, 3, 3))
    tr = np.zeros((n, views, 3))
    centers = np.zeros((n, views, 3))
    for v in range(views):
        K[v] = _intrinsics(rng, size, rig.focal)
        d, h = rng.uniform(*rig.distance), rng.uniform(*rig.height)
        c = middle + np.array([d * np.cos(az[v]), d * np.sin(az[v]), 0.0])
        c[2] = h
        aim = middle + np.r_[rng.uniform(-0.1, 0.1, 2), 0.0]
        aim[2] = rig.aim_height + rng.uniform(-0.05, 0.05)
        r = look_at(c[None], aim[None], np.deg2rad(rng.uniform(-2.0, 2.0, 1)))[0]
        R[:, v] = r
        tr[:, v] = -r @ c
        centers[:, v] = c
    return K, R, tr, centers
