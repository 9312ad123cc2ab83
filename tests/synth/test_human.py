"""The procedural person: Human3.6M skeleton, rigid bones, every activity, feet on the ground."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.synth.human import ACTIVITIES, BONES, JOINT_NAMES, J, activity_script, animate_human, human_skeleton

N = 900


@pytest.fixture(scope="module")
def person() -> np.ndarray:
    return animate_human(N, np.random.default_rng(0))


def test_skeleton_is_human36m() -> None:
    sk = human_skeleton()
    assert sk.num_joints == 17 and sk.names[0] == "hip" and sk.names[10] == "head"
    assert sk.names[1].startswith("right") and sk.names[4].startswith("left")
    flip = sk.flip_permutation()
    assert [sk.names[i] for i in flip][11:14] == ["right_shoulder", "right_elbow", "right_wrist"]
    assert len(sk.pairs) == 6 and len(sk.bones) == 16


def test_bones_are_rigid_and_the_person_is_human_sized(person) -> None:
    for a, b in BONES:
        length = np.linalg.norm(person[:, a] - person[:, b], axis=-1)
        assert np.ptp(length) < 1e-6, (JOINT_NAMES[a], JOINT_NAMES[b])
    assert 1.55 < person[:, J["head"], 2].max() < 1.85
    assert person[:, [J["left_foot"], J["right_foot"]], 2].min() >= 0.079


def test_every_activity_happens_and_blends() -> None:
    act = activity_script(N, np.random.default_rng(3))
    np.testing.assert_allclose(act.sum(-1), 1.0)
    assert set(act.argmax(-1)) == set(range(len(ACTIVITIES)))
    assert ((act > 0.2) & (act < 0.8)).any(-1).mean() < 0.3  # mostly one activity at a time


def test_motion_is_non_rigid_and_travels(person) -> None:
    pelvis = person[:, J["hip"]]
    assert np.ptp(pelvis[:, 2]) > 0.25  # crouching lowers the pelvis
    assert np.linalg.norm(np.diff(pelvis[:, :2], axis=0), axis=-1).sum() > 5.0  # walks metres
    wrist = person[:, J["left_wrist"], 2] - person[:, J["left_shoulder"], 2]
    assert wrist.max() > -0.2  # an arm is raised above the elbow-down pose at some point
    # genuinely non-rigid: the shape's spread around a rigid fit is large
    c = person - person.mean(1, keepdims=True)
    assert np.linalg.svd(c.reshape(N, -1), compute_uv=False)[3] > 0.05 * np.sqrt(N)


def test_deterministic_by_rng() -> None:
    a = animate_human(60, np.random.default_rng(5))
    np.testing.assert_array_equal(a, animate_human(60, np.random.default_rng(5)))
    assert np.abs(a - animate_human(60, np.random.default_rng(6))).max() > 0.1
