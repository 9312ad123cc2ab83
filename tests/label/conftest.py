"""Fixtures of the ``mbw label`` tests: a small synthetic recording (2 views x 40 frames,
160x120) with its ground truth, copied fresh for each test, and a run directory on it."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from mbw.codecs.heatmaps import HeatmapCodec
from mbw.synth.scene import generate_scene, write_scene

FRAMES, SIZE = 40, (160, 120)


@pytest.fixture(scope="session")
def scene(tmp_path_factory):
    """(scene, folder) of a rendered synthetic scene."""
    sc = generate_scene(views=2, frames=FRAMES, size=SIZE, seed=0, label_fraction=0.1)
    out = write_scene(sc, tmp_path_factory.mktemp("label") / "scene")
    return sc, out


def make_root(scene, dst: Path) -> Path:
    """A recording with images and skeleton.json but no labels yet, at ``dst``."""
    _, src = scene
    shutil.copytree(src / "images", dst / "images")
    shutil.copy(src / "skeleton.json", dst / "skeleton.json")
    return dst


def make_run(scene, run: Path) -> Path:
    """A run on the scene as ``mbw fit`` leaves it, at ``run``: final labels (ground truth with
    frames 10-14 of view 2 rejected and moved), frames_to_label.csv and the last labels.npz."""
    from mbw.bootstrap.select import frames_to_label, frames_to_label_csv
    from mbw.io.zoo import make_frames, save_zoo
    from mbw.labels import JointState, LabelSet

    sc, _ = scene
    W = sc.W.astype(np.float64).copy()
    accepted = np.ones(W.shape[:2], bool)
    accepted[10:15, 1] = False
    W[10:15, 1] += 6.0
    residual = np.full(W.shape[:3], 0.01, np.float32)
    residual[10:15, 1] = 0.2
    residual[20, 0, 3] = 0.5  # one joint of an accepted sample corrected by the loop
    joint_state = np.where(accepted[..., None], JointState.ACCEPTED, JointState.REJECTED).repeat(W.shape[2], -1)
    joint_state[20, 0, 3] = JointState.CORRECTED
    frames = make_frames(np.full_like(W, np.nan), W_pred=W, confidence=accepted)
    for v, view in enumerate(frames):
        for i, f in enumerate(view):
            f["uncertainty"] = float(residual[i, v].max())
    save_zoo(run / "labels", sc.view_names, frames)
    ls = LabelSet(W=W.astype(np.float32), manual=np.zeros_like(accepted), residual=residual, accepted=accepted,
                  joint_state=joint_state, meta={"threshold": 0.05})
    (run / "iterations" / "iter_01").mkdir(parents=True)
    ls.save(run / "iterations" / "iter_01" / "labels.npz")
    (run / "frames_to_label.csv").write_text(frames_to_label_csv(frames_to_label(ls), sc.view_names))
    return run


@pytest.fixture
def root(scene, tmp_path) -> Path:
    return make_root(scene, tmp_path / "rec")


@pytest.fixture
def run_dir(scene, root, tmp_path) -> Path:
    return make_run(scene, tmp_path / "run")


@pytest.fixture(scope="module")
def recording_with_run(scene, tmp_path_factory) -> tuple[Path, Path]:
    """(root, run) shared by the tests of one module (the browser tests share one server)."""
    d = tmp_path_factory.mktemp("shared")
    return make_root(scene, d / "rec"), make_run(scene, d / "run")


def save_detector(path: Path, skeleton, seed: int = 0, input_size: int = 64) -> Path:
    """An untrained detector checkpoint for ``skeleton`` at ``path`` (as RUN/detector.ckpt):
    its keypoints are arbitrary but deterministic, which is all the plumbing tests need."""
    import torch

    from mbw.models.detector import KeypointDetector

    torch.manual_seed(seed)
    model = KeypointDetector.from_skeleton(skeleton, backbone="hrnet_tiny_w8",
                                           codec=HeatmapCodec(input_size, input_size // 4))
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}, path)
    return path


@pytest.fixture(scope="session")
def detector_checkpoint():
    """:func:`save_detector`, for tests."""
    return save_detector
