"""The procedural quadruped: skeleton, determinism, genuinely non-rigid motion, gait, path."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.synth.animal import (
    BONE_RADII,
    BONES,
    TROT_SPEEDS,
    J,
    animate_quadruped,
    quadruped_skeleton,
)
from mbw.synth.motion import walk_path

N = 150


@pytest.fixture(scope="module")
def walk() -> np.ndarray:
    return animate_quadruped(N, np.random.default_rng(0))


def _align(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Similarity-align X (P,3) onto Y (P,3) (rotation without reflection)."""
    xm, ym = X.mean(0), Y.mean(0)
    x, y = X - xm, Y - ym
    u, s, vt = np.linalg.svd(x.T @ y)
    d = np.sign(np.linalg.det(u @ vt))
    D = np.diag([1.0, 1.0, d])
    rot = u @ D @ vt
    scale = (s * np.diag(D)).sum() / (x ** 2).sum()
    return scale * x @ rot + ym


def test_skeleton_is_a_quadruped() -> None:
    sk = quadruped_skeleton()
    assert 16 <= sk.num_joints <= 24
    assert len(sk.bones) == len(BONES) == len(BONE_RADII)
    # bones form a tree spanning all joints
    assert len(sk.bones) == sk.num_joints - 1
    assert {j for b in sk.bones for j in b} == set(range(sk.num_joints))
    for a, b in sk.pairs:
        assert "left" in sk.names[a] and sk.names[b] == sk.names[a].replace("left", "right")
    assert len(sk.pairs) >= 6
    for name in ("nose", "neck", "tail_base", "tail_tip", "front_left_paw", "back_right_knee"):
        assert name in sk.names


def test_shape_and_determinism(walk: np.ndarray) -> None:
    assert walk.shape == (N, 20, 3)
    assert np.isfinite(walk).all()
    again = animate_quadruped(N, np.random.default_rng(0))
    np.testing.assert_array_equal(walk, again)
    other = animate_quadruped(N, np.random.default_rng(1))
    assert np.abs(other - walk).max() > 0.1


def test_non_rigid(walk: np.ndarray) -> None:
    """After similarity alignment to frame 0 the shape still changes by centimetres."""
    resid = np.array([np.sqrt(((_align(walk[i], walk[0]) - walk[0]) ** 2).sum(-1).mean())
                      for i in range(N)])
    assert resid.max() > 0.05
    assert np.median(resid[1:]) > 0.02
    # legs move relative to the spine: paw-to-withers distance varies
    for paw in ("front_left_paw", "back_right_paw"):
        d = np.linalg.norm(walk[:, J[paw]] - walk[:, J["withers"]], axis=-1)
        assert d.max() - d.min() > 0.08
    # tail swings relative to the body axis
    side = np.cross(walk[:, J["withers"]] - walk[:, J["tail_base"]], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side, axis=-1, keepdims=True)
    lateral = ((walk[:, J["tail_tip"]] - walk[:, J["tail_base"]]) * side).sum(-1)
    assert lateral.max() > 0.05 and lateral.min() < -0.05


def test_leg_segments_keep_their_length(walk: np.ndarray) -> None:
    for leg, knee in (("front_left", "elbow"), ("front_right", "elbow"), ("back_left", "knee")):
        root = "shoulder" if knee == "elbow" else "hip"
        for a, b in ((f"{leg}_{root}", f"{leg}_{knee}"), (f"{leg}_{knee}", f"{leg}_paw"),
                     ("neck", "nose"), ("tail_mid", "tail_tip")):
            L = np.linalg.norm(walk[:, J[a]] - walk[:, J[b]], axis=-1)
            np.testing.assert_allclose(L, L[0], atol=1e-6)


def test_gait_is_phase_shifted_and_paws_touch_the_ground(walk: np.ndarray) -> None:
    h = {leg: walk[:, J[f"{leg}_paw"], 2] for leg in
         ("front_left", "front_right", "back_left", "back_right")}
    for z in h.values():
        assert z.min() > 0.0 and z.min() < 0.05  # stance on the ground
        assert z.max() > 0.07  # swing lifts the paw
    lifted = {k: v > 0.045 for k, v in h.items()}
    # left and right legs of a pair do not swing together
    assert (lifted["front_left"] & lifted["front_right"]).mean() < 0.05
    assert (lifted["back_left"] & lifted["back_right"]).mean() < 0.05
    # at any time most legs are on the ground
    assert (sum(lifted.values()) <= 2).all()


def test_walks_a_curved_path(walk: np.ndarray) -> None:
    mid = 0.5 * (walk[:, J["withers"]] + walk[:, J["tail_base"]])
    step = np.linalg.norm(np.diff(mid[:, :2], axis=0), axis=-1)
    assert step.sum() > 1.5  # metres in 5 s
    fwd = walk[:, J["withers"], :2] - walk[:, J["tail_base"], :2]
    heading = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    assert np.ptp(heading) > np.deg2rad(30)
    assert np.abs(mid[:, :2]).max() < 3.0  # stays in the arena


def test_walk_turns_into_a_trot_when_fast() -> None:
    """Diagonal legs swing together in the trot (fast) and not in the walk (slow)."""
    n = 300
    t = np.arange(n) / 30.0
    # walk_path is the first user of the generator inside animate_quadruped: same speeds
    speed = walk_path(np.random.default_rng(2), t, 30.0, 1.1)[3]
    X = animate_quadruped(n, np.random.default_rng(2))
    fast, slow = speed > TROT_SPEEDS[1], speed < TROT_SPEEDS[0]
    assert fast.sum() > 20 and slow.sum() > 20
    up = {k: X[:, J[f"{k}_paw"], 2] > 0.045 for k in ("front_left", "back_right")}
    together = up["front_left"] & up["back_right"]
    assert together[fast].mean() > 0.2
    assert together[slow].mean() < 0.15
