"""Synthetic multi-view scenes: the built-in demo and test data.

A procedurally animated, textured quadruped walks on a textured ground and is filmed by 2-4
handheld virtual cameras. :func:`generate_scene` builds the ground truth (deterministic by
seed), :meth:`Scene.render` draws a frame, :func:`write_scene` writes the MBW-Zoo layout and
:func:`ensure_scene` caches scenes on disk.
"""

from mbw.synth.animal import animate_quadruped, quadruped_skeleton
from mbw.synth.scene import (
    GENERATOR_VERSION,
    Scene,
    default_cache_dir,
    ensure_scene,
    generate_scene,
    is_scene_dir,
    scene_key,
    write_scene,
)

__all__ = [
    "GENERATOR_VERSION", "Scene", "animate_quadruped", "default_cache_dir", "ensure_scene",
    "generate_scene", "is_scene_dir", "quadruped_skeleton", "scene_key", "write_scene",
]
