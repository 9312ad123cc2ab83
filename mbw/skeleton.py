"""The skeleton of a category: joint names, bones and left/right pairs."""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic
from mbw.io.jsonfile import read_json


@dataclass(frozen=True)
class Skeleton:
    """Joint names, bones (index pairs) and left/right joint pairs (index pairs)."""

    names: tuple[str, ...]
    bones: tuple[tuple[int, int], ...] = ()
    pairs: tuple[tuple[int, int], ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "bones", tuple((int(a), int(b)) for a, b in self.bones))
        object.__setattr__(self, "pairs", tuple((int(a), int(b)) for a, b in self.pairs))
        p = len(self.names)
        if p == 0:
            raise ValueError("a skeleton needs at least one joint")
        if len(set(self.names)) != p:
            raise ValueError("joint names must be unique")
        for a, b in (*self.bones, *self.pairs):
            if not (0 <= a < p and 0 <= b < p) or a == b:
                raise ValueError(f"joint pair ({a}, {b}) is out of range for {p} joints")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def flip_permutation(self) -> list[int]:
        """Index permutation that swaps every left joint with its right twin."""
        perm = list(range(self.num_joints))
        for a, b in self.pairs:
            perm[a], perm[b] = b, a
        return perm

    def with_inferred_pairs(self) -> tuple[Skeleton, bool]:
        """This skeleton, with left/right pairs inferred from the joint names when it has none.

        Returns the skeleton and whether pairs were inferred (see :func:`pairs_from_names`).
        """
        if self.pairs:
            return self, False
        pairs = pairs_from_names(self.names)
        return (replace(self, pairs=tuple(pairs)), True) if pairs else (self, False)

    def describe_pairs(self) -> str:
        """``"left_ear/right_ear, l_paw/r_paw"``: the pairs by name, for the log."""
        return ", ".join(f"{self.names[a]}/{self.names[b]}" for a, b in self.pairs)

    @classmethod
    def generic(cls, num_joints: int) -> Skeleton:
        """A skeleton with joints named ``j0..j{P-1}``, no bones and no pairs."""
        return cls(names=tuple(f"j{i}" for i in range(num_joints)))

    def to_dict(self) -> dict:
        return {
            "names": list(self.names),
            "bones": [list(b) for b in self.bones],
            "pairs": [list(p) for p in self.pairs],
        }

    @classmethod
    def from_dict(cls, d: dict, num_joints: int | None = None) -> Skeleton:
        """Build from ``{"names", "bones", "pairs"}``; ``joint_connections`` is read as bones."""
        bones = d.get("bones", d.get("joint_connections", []))
        names = d.get("names")
        if names is None:
            n = num_joints
            if n is None:
                n = 1 + max((max(b) for b in bones), default=-1)
            names = [f"j{i}" for i in range(n)]
        return cls(names=tuple(names), bones=tuple(map(tuple, bones)),
                   pairs=tuple(map(tuple, d.get("pairs", []))))

    def save(self, path: str | os.PathLike) -> None:
        write_text_atomic(path, json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike, num_joints: int | None = None) -> Skeleton:
        path = Path(path)
        d = read_json(path, "skeleton JSON")
        if not isinstance(d, dict):
            raise InputError(path, "a skeleton JSON must be an object with 'names', 'bones', 'pairs'")
        try:
            return cls.from_dict(d, num_joints=num_joints)
        except (TypeError, ValueError) as exc:
            raise InputError(path, f"invalid skeleton: {exc}") from None


_LEFT, _RIGHT = ("left", "l"), ("right", "r")


def _segments(name: str) -> list[str]:
    """Lower-case name segments: split at ``_ - . space`` and at camelCase boundaries
    (``LeftHand`` -> left, hand; ``earL`` -> ear, l; ``LEar`` -> l, ear)."""
    segs: list[str] = []
    for part in re.split(r"[_\-.\s]+", name):
        segs += re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", part) or ([part] if part else [])
    return [s.lower() for s in segs]


def _side_and_stem(name: str) -> tuple[str, str] | None:
    """``("left", "ear")`` for ``left_ear``, ``LeftEar``, ``earL``, ``l_ear``, ``leftear``; None for a
    midline joint or an ambiguous name (two side markers)."""
    segs = _segments(name)
    sides = [i for i, s in enumerate(segs) if s in _LEFT or s in _RIGHT]
    if len(sides) == 1:
        i = sides[0]
        stem = "".join(segs[:i] + segs[i + 1:])
        return ("left" if segs[i] in _LEFT else "right", stem) if stem else None
    if sides:
        return None
    # DeepLabCut's examples fuse the word: "leftear", "rightforepaw", "earleft"
    joined = "".join(segs)
    for side in ("left", "right"):
        for stem in (joined[len(side):] if joined.startswith(side) else "",
                     joined[:-len(side)] if joined.endswith(side) else ""):
            if len(stem) >= 2:
                return side, stem
    return None


def pairs_from_names(names: tuple[str, ...] | list[str]) -> list[tuple[int, int]]:
    """Left/right joint pairs inferred from joint names, as DeepLabCut and SLEAP users name them.

    A joint is lateral when its name has one side marker: ``left``/``right`` or ``l``/``r`` as a
    prefix or suffix word (``left_ear``, ``l_paw``, ``paw_R``, ``LeftHand``, ``earL``) or a fused
    ``left``/``right`` prefix or suffix (``leftear``). Two joints pair when the rest of their names
    (the stem) agree and the stem has exactly one left and one right joint.

    Returns (left index, right index) pairs, ordered by the left index.
    """
    groups: dict[str, dict[str, list[int]]] = {}
    for i, name in enumerate(names):
        found = _side_and_stem(str(name))
        if found is not None:
            groups.setdefault(found[1], {"left": [], "right": []})[found[0]].append(i)
    pairs = [(g["left"][0], g["right"][0]) for g in groups.values() if len(g["left"]) == 1 and len(g["right"]) == 1]
    return sorted(pairs)
