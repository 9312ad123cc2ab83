"""Shared data of the shape prior's tests: a tiny synthetic non-rigid sequence, and a prior fitted
on it once per module."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbw.prior import PriorConfig, PriorModelConfig, PriorTrainingConfig, ShapePriorFilter


def _nonrigid_scene(
    frames: int = 120, views: int = 2, joints: int = 10, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Random linear shape basis (K=2) + static random cameras + weak projection: W, S."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(joints, 3))
    basis = rng.normal(size=(2, joints, 3)) * 0.4
    t = np.linspace(0, 4 * np.pi, frames)
    coef = np.stack([np.sin(0.7 * t), np.cos(1.3 * t + 1)], 1)
    S = base + np.einsum("nk,kpd->npd", coef, basis)
    Ws = []
    for _ in range(views):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        Ws.append(100 * S @ q[:2].T + 300 + rng.normal(size=2) * 20)
    W = np.stack(Ws, 1) + rng.normal(size=(frames, views, joints, 2)) * 0.3
    return W.astype(np.float32), S.astype(np.float32)


@pytest.fixture(scope="session")
def nonrigid_scene():
    """The scene generator: ``nonrigid_scene(frames=120, views=2, joints=10, seed=0) -> (W, S)``."""
    return _nonrigid_scene


@pytest.fixture(scope="session")
def prior_config() -> PriorConfig:
    """A small, fast prior."""
    return PriorConfig(seed=0, model=PriorModelConfig(dims=(48, 24)),
                       training=PriorTrainingConfig(lr=1e-2, max_steps=400, steps_per_epoch=20, patience=100,
                                                    batch_size=48))


@pytest.fixture(scope="module")
def fitted(prior_config) -> tuple[ShapePriorFilter, np.ndarray, np.ndarray, np.ndarray]:
    torch.set_num_threads(1)
    W, S = _nonrigid_scene()
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::10] = True  # 12 frames
    return ShapePriorFilter(prior_config).fit(W, trusted), W, S, trusted
