"""The skeleton of a category: joint names, bones and left/right pairs."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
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
