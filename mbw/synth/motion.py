"""Motion building blocks shared by the synthetic categories: smooth noise, rotations, two-link
inverse kinematics and a wandering walk path (z-up world, metres, seconds)."""

from __future__ import annotations

import numpy as np


def smooth_noise(rng: np.random.Generator, t: np.ndarray, freq: tuple[float, float],
                 terms: int = 4) -> np.ndarray:
    """A smooth random signal of ``t`` (seconds) with unit-ish amplitude and frequencies in
    ``freq`` (Hz): a sum of ``terms`` sinusoids with random frequencies and phases."""
    f = rng.uniform(freq[0], freq[1], terms)
    ph = rng.uniform(0.0, 2.0 * np.pi, terms)
    amp = rng.uniform(0.5, 1.0, terms)
    out = (amp[:, None] * np.sin(2.0 * np.pi * f[:, None] * t[None] + ph[:, None])).sum(0)
    return out / np.sqrt((amp ** 2).sum() / 2.0)


def rot_z(a: np.ndarray) -> np.ndarray:
    """(N,) angles -> (N, 3, 3) rotations about z."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def rot_y(a: np.ndarray) -> np.ndarray:
    """(N,) angles -> (N, 3, 3) rotations about y; a positive angle tips +x downwards."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def rot_x(a: np.ndarray) -> np.ndarray:
    """(N,) angles -> (N, 3, 3) rotations about x."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def apply_rotation(Rm: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,3,3) @ (N,3) -> (N,3)."""
    return np.einsum("nij,nj->ni", Rm, v)


def two_link_ik(root: np.ndarray, target: np.ndarray, lengths: tuple[float, float],
                 sign: float) -> tuple[np.ndarray, np.ndarray]:
    """Knee and (reachable) paw for a two-segment leg from ``root`` (N,3) towards ``target``.

    The knee bends in the plane of the leg and the body's forward axis (+x): forwards for
    ``sign = +1``, backwards for ``sign = -1``. Returns (knee (N,3), paw (N,3)).
    """
    l1, l2 = lengths
    d_vec = target - root
    d = np.linalg.norm(d_vec, axis=-1, keepdims=True)
    u = d_vec / np.maximum(d, 1e-9)
    d = np.clip(d, abs(l1 - l2) + 1e-3, (l1 + l2) * 0.995)
    paw = root + u * d
    fwd = np.broadcast_to(np.array([1.0, 0.0, 0.0]), u.shape)
    w = fwd - (fwd * u).sum(-1, keepdims=True) * u
    w /= np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-9)
    a = (l1 ** 2 - l2 ** 2 + d ** 2) / (2.0 * d)
    h = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    return root + a * u + sign * h * w, paw


def walk_path(rng: np.random.Generator, t: np.ndarray, fps: float, arena: float,
              speed: tuple[float, float, float, float] = (0.64, 0.2, 0.3, 1.1), turn: float = 0.45
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position (N,2), heading (N,), heading rate (N,) rad/s and speed (N,) m/s of a walk that
    turns smoothly and is steered back towards the origin when it strays beyond ``arena``.

    ``speed`` is (mean, amplitude, min, max) m/s of the smoothly varying speed; ``turn`` the
    amplitude (rad/s) of the random turning."""
    n = len(t)
    mean, amp, lo, hi = speed
    speed_t = np.clip(mean + amp * smooth_noise(rng, t, (0.03, 0.12)), lo, hi)
    turn_t = turn * smooth_noise(rng, t, (0.02, 0.10))
    pos = np.zeros((n, 2))
    heading = np.zeros(n)
    rate = np.zeros(n)
    pos[0] = rng.uniform(-0.3, 0.3, 2) * arena
    heading[0] = rng.uniform(-np.pi, np.pi)
    dt = 1.0 / fps
    for i in range(n):
        p, h = pos[i], heading[i]
        r = float(np.linalg.norm(p))
        err = np.angle(np.exp(1j * (np.arctan2(-p[1], -p[0]) - h)))
        rate[i] = turn_t[i] + 1.2 * err * min(r / arena, 1.5) ** 2
        if i + 1 < n:
            heading[i + 1] = h + rate[i] * dt
            pos[i + 1] = p + speed_t[i] * dt * np.array([np.cos(h), np.sin(h)])
    return pos, heading, rate, speed_t
