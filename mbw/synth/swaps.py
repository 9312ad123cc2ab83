"""Swap scenes: a synthetic scene's true 2D with known left/right exchanges in one view, the test
data of :func:`mbw.swaps.correct_swaps` (tests/test_swaps.py, ``python -m benchmarks.swaps --synthetic``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mbw.boxes import box_diagonal
from mbw.swaps import exchange_groups
from mbw.synth.scene import Scene, generate_scene


class SwapScene(NamedTuple):
    """A scene and its labels with exchanges (unpacks as ``scene, W, W_swapped, diag, wrong``)."""

    scene: Scene
    W: np.ndarray  # (N, V, P, 2) the true 2D plus 1 px noise
    W_swapped: np.ndarray  # (N, V, P, 2) W with the exchanges
    diag: np.ndarray  # (N, V) the true box diagonals
    wrong: np.ndarray  # (N, V, P) the joints an exchange put more than 5% of the box diagonal off


def swap_scene(views: int, seed: int, category: str = "quadruped", stretches: int = 12) -> SwapScene:
    """True 2D (perspective, lens distortion, 1 px noise) of a 300-frame scene with limb chains
    (70%) or single left/right pairs exchanged in one view over ``stretches`` stretches of 5-30
    frames (never on manual frames); deterministic by ``seed``."""
    sc = generate_scene(views=views, frames=300, seed=seed, category=category)
    sk = sc.skeleton
    rng = np.random.default_rng(100 + seed)
    W = sc.W + rng.normal(0.0, 1.0, sc.W.shape).astype(np.float32)
    chains = [g for g in exchange_groups(sk.pairs, sk.bones) if 1 < len(g) < len(sk.pairs)]
    Wb = W.copy()
    for _ in range(stretches):
        g = chains[rng.integers(len(chains))] if rng.random() < 0.7 else [sk.pairs[rng.integers(len(sk.pairs))]]
        v = int(rng.integers(views))
        t0, length = int(rng.integers(0, len(W) - 30)), int(rng.integers(5, 30))
        fr = np.arange(t0, t0 + length)
        fr = fr[~sc.manual[fr, v]]
        for a, b in g:
            Wb[fr, v, a], Wb[fr, v, b] = Wb[fr, v, b].copy(), Wb[fr, v, a].copy()
    diag = box_diagonal(sc.W)
    wrong = np.linalg.norm(Wb - W, axis=-1) / diag[..., None] > 0.05
    return SwapScene(sc, W, Wb, diag, wrong)
