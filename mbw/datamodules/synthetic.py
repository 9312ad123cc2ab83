"""A DataModule for the built-in synthetic scene: the demo and the tests run on it.

The scene (an animated textured quadruped filmed by handheld virtual cameras, or a person
filmed by static cameras with lens distortion, see :mod:`mbw.synth`) is generated once and
cached on disk, then read like any MBW-Zoo folder.
"""

from __future__ import annotations

from typing import Literal

from mbw.datamodules.zoo import MBWZooDataModule


class SyntheticDataModule(MBWZooDataModule):
    """The synthetic scene for the given parameters (generated on first use, then cached).

    Args:
        views: number of cameras (2-4).
        frames: number of frames.
        width: image width in pixels.
        height: image height in pixels.
        scene_seed: seed of the scene (animation, cameras, textures, manual frames).
        label_fraction: fraction of frames with manual labels.
        cache_dir: where scenes are cached (default ``$MBW_CACHE`` or ``~/.cache/mbw/scenes``).
        category: ``"quadruped"`` or ``"human"``.
        cameras: ``"handheld"`` or ``"static"`` (default: the category's).
        **kwargs: see :class:`~mbw.datamodules.base.MultiViewKeypointDataModule`.
    """

    def __init__(
        self,
        views: int = 2,
        frames: int = 300,
        width: int = 320,
        height: int = 240,
        scene_seed: int = 0,
        label_fraction: float = 0.015,
        cache_dir: str | None = None,
        category: Literal["quadruped", "human"] = "quadruped",
        cameras: Literal["handheld", "static"] | None = None,
        **kwargs,
    ) -> None:
        from mbw.synth import ensure_scene

        root = ensure_scene(cache_dir, views=views, frames=frames, size=(width, height),
                            seed=scene_seed, label_fraction=label_fraction, category=category,
                            cameras=cameras)
        super().__init__(root=root, **kwargs)
        self.scene_params = dict(views=views, frames=frames, width=width, height=height,
                                 scene_seed=scene_seed, label_fraction=label_fraction,
                                 category=category, cameras=cameras)
