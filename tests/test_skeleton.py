"""Skeletons: left/right pairs inferred from joint names the way DeepLabCut and SLEAP users name them."""

from __future__ import annotations

import pytest

from mbw.skeleton import Skeleton, pairs_from_names
from mbw.synth import animal, human


def named(names: list[str]) -> list[tuple[str, str]]:
    return [(names[a], names[b]) for a, b in pairs_from_names(names)]


@pytest.mark.parametrize("left,right", [
    ("left_ear", "right_ear"), ("l_paw", "r_paw"), ("paw_L", "paw_R"), ("LeftHand", "RightHand"),
    ("earL", "earR"), ("LHip", "RHip"), ("leftforepaw", "rightforepaw"), ("ear-left", "ear-right"),
    ("Left Wrist", "Right Wrist"), ("front_left_paw", "front_right_paw"),
])
def test_a_left_right_twin_pairs_in_every_naming_convention(left, right):
    assert named(["nose", right, left, "tail"]) == [(left, right)]


def test_midline_ambiguous_and_unmatched_names_do_not_pair():
    assert named(["nose", "spine1", "tail", "lower", "rear", "L", "R"]) == []  # no side word, bare sides
    assert named(["left_ear", "ear_left", "right_ear"]) == []  # two left ears: which one is the twin?
    assert named(["left_ear", "right_paw"]) == []
    assert named(["left_right_x", "right_y"]) == []  # two side markers in one name


@pytest.mark.parametrize("category", [animal, human])
def test_inferred_pairs_are_the_built_in_categories_declared_pairs(category):
    declared = {tuple(sorted(p)) for p in category.LEFT_RIGHT}
    assert {tuple(sorted(p)) for p in pairs_from_names(category.JOINT_NAMES)} == declared


def test_a_skeleton_with_pairs_keeps_them_and_one_without_gets_them_from_its_names():
    given = Skeleton(names=("left_ear", "right_ear", "nose"), pairs=())
    inferred, changed = given.with_inferred_pairs()
    assert changed and inferred.pairs == ((0, 1),) and inferred.describe_pairs() == "left_ear/right_ear"
    explicit = Skeleton(names=("left_ear", "right_ear", "a", "b"), pairs=((2, 3),))
    assert explicit.with_inferred_pairs() == (explicit, False)
    midline = Skeleton(names=("nose", "tail"))
    assert midline.with_inferred_pairs() == (midline, False)
