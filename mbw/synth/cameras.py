"""Handheld virtual phone cameras that film the animal from around it.

Each camera stands on a circle around the arena, 30-90 degrees in azimuth from its neighbour,
and loosely tracks the animal's centroid. Its position drifts slowly (the person shifts their
weight) and shakes a little every frame; its orientation follows the target with lag, a slow
roll and a per-frame jitter. Conventions (OpenCV): world -> camera ``x_cam = R X + t``, pixel
``K x_cam / z``; the world is z-up, the camera's y axis points down the image.
"""

from __future__ import annotations

import numpy as np

from mbw.synth.animal import smooth_noise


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
                     rng: np.random.Generator, fps: float = 30.0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intrinsics and per-frame extrinsics of ``views`` handheld cameras tracking ``target``.

    Args:
        target: (N, 3) the point to film (the animal's centroid), world metres.
        views: number of cameras V.
        size: (width, height) of the images in pixels.
        rng: the random generator (the result is deterministic given it).
        fps: frame rate, for the time scales of drift and shake.

    Returns:
        K (V, 3, 3), R (N, V, 3, 3), t (N, V, 3) with ``x_cam = R X + t``, and the camera
        centres (N, V, 3).
    """
    n = len(target)
    width, height = size
    tt = np.arange(n) / fps
    az = camera_azimuths(views, rng)
    K = np.zeros((views, 3, 3))
    R = np.zeros((n, views, 3, 3))
    tr = np.zeros((n, views, 3))
    centers = np.zeros((n, views, 3))
    for v in range(views):
        f = width * rng.uniform(1.2, 1.4)
        K[v] = [[f, 0.0, width / 2.0 + rng.uniform(-0.02, 0.02) * width],
                [0.0, f, height / 2.0 + rng.uniform(-0.02, 0.02) * height], [0.0, 0.0, 1.0]]
        # Where the person stands: slow drift in azimuth, distance and height; breathing; shake.
        a = az[v] + np.deg2rad(3.0) * np.tanh(smooth_noise(rng, tt, (0.01, 0.06)))
        dist = rng.uniform(3.0, 3.5) + 0.15 * smooth_noise(rng, tt, (0.01, 0.06))
        h = rng.uniform(1.25, 1.55) + 0.05 * smooth_noise(rng, tt, (0.02, 0.1)) \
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
