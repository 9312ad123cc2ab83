"""The built-in synthetic categories: what moves, what it looks like and how it is filmed.

A :class:`Category` bundles a skeleton, an animation (world joints in metres), a body look for
the rasteriser, the camera rig and the unit the ground-truth 3D is written in. The scene
machinery (:mod:`mbw.synth.scene`) is the same for every category.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mbw.errors import ConfigError
from mbw.skeleton import Skeleton
from mbw.synth import animal, human
from mbw.synth.cameras import CameraRig
from mbw.synth.render import Body


@dataclass(frozen=True)
class Category:
    """A synthetic subject and how it is filmed.

    ``animate(frames, rng, fps)`` returns world joints (N, P, 3) in metres; ``body(rng)`` the
    look; ``cameras`` is the default camera kind (``"handheld"`` or ``"static"``); ``unit`` is
    the unit of the written ground-truth 3D and camera translations (``"m"`` or ``"mm"``).
    """

    name: str
    skeleton: Callable[[], Skeleton]
    animate: Callable[[int, np.random.Generator, float], np.ndarray]
    body: Callable[[np.random.Generator], Body]
    handheld_rig: CameraRig
    static_rig: CameraRig
    cameras: str = "handheld"
    unit: str = "m"

    @property
    def metres_per_unit(self) -> float:
        return {"m": 1.0, "mm": 1e-3}[self.unit]

    def rig(self, cameras: str) -> CameraRig:
        return self.handheld_rig if cameras == "handheld" else self.static_rig


CATEGORIES: dict[str, Category] = {
    "quadruped": Category(
        name="quadruped", skeleton=animal.quadruped_skeleton,
        animate=lambda n, rng, fps: animal.animate_quadruped(n, rng, fps=fps),
        body=animal.quadruped_body, handheld_rig=CameraRig(),
        static_rig=CameraRig(distance=(3.0, 3.5), height=(1.25, 1.55), focal=(1.0, 1.2), aim_height=0.4),
    ),
    "human": Category(
        name="human", skeleton=human.human_skeleton,
        animate=lambda n, rng, fps: human.animate_human(n, rng, fps=fps),
        body=human.human_body,
        # phones held at eye level 4-5 m away, and wall/tripod cameras as in a motion-capture
        # room (about 4-5.5 m from the middle, 1-2.2 m high, wide lenses with barrel distortion)
        handheld_rig=CameraRig(distance=(4.0, 5.0), height=(1.4, 1.7), focal=(0.95, 1.15),
                               aim_height=0.9, k1=(-0.10, -0.02)),
        static_rig=CameraRig(distance=(4.0, 5.5), height=(1.0, 2.2), focal=(0.85, 1.05),
                             aim_height=0.85, k1=(-0.18, -0.05)),
        cameras="static", unit="mm",
    ),
}
CAMERA_KINDS: tuple[str, ...] = ("handheld", "static")


def get_category(name: str) -> Category:
    """The category called ``name``, else :class:`~mbw.errors.ConfigError`."""
    try:
        return CATEGORIES[name]
    except (KeyError, TypeError):
        raise ConfigError(f"synthetic scene: category must be one of {', '.join(CATEGORIES)}, "
                          f"got {name!r}") from None
