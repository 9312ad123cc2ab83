"""A detector on new videos and frame folders: every view of its own length written, one call per
view, the box and the confidence floor used; bad inputs and settings refused before any work."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from mbw.codecs.heatmaps import HeatmapCodec
from mbw.errors import InputError
from mbw.io.dlc import read_dlc_csv
from mbw.io.zoo import read_view
from mbw.models.detector import KeypointDetector
from mbw.predict_videos import PredictConfig, check_inputs, predict_videos
from mbw.skeleton import Skeleton

JOINTS = Skeleton(names=("nose", "tail"), bones=((0, 1),))


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """An untrained detector's checkpoint, as mbw fit saves one (the tests check the plumbing)."""
    torch.manual_seed(1)
    detector = KeypointDetector.from_skeleton(JOINTS, backbone="hrnet_tiny_w8", codec=HeatmapCodec(32, 8))
    saved = {"state_dict": detector.state_dict(), "hyper_parameters": dict(detector.hparams)}
    torch.save(saved, path := tmp_path_factory.mktemp("ckpt") / "detector.ckpt")
    return path


def _folder(path, n, size=(40, 30)):
    path.mkdir(parents=True)
    rng = np.random.default_rng(n)
    for i in range(n):
        cv2.imwrite(str(path / f"img{i}.png"), rng.integers(0, 255, (size[1], size[0], 3)).astype(np.uint8))
    return path


def test_frame_folders_of_different_lengths_each_written_with_their_box(tmp_path, ckpt):
    inputs = [_folder(tmp_path / "a", 3), _folder(tmp_path / "b", 2)]
    seen = []
    done = predict_videos(ckpt, inputs, "frames", tmp_path / "out", PredictConfig(box=(2, 3, 30, 25), device="cpu"),
                          progress=False, on_view=lambda v: seen.append((v.name, (tmp_path / "out" / f"{v.name}.csv")
                                                                         .is_file())))
    assert seen == [("CAM_1", True), ("CAM_2", True)]  # called once each view is written
    assert [(v.name, v.path, v.num_frames, v.peak.shape) for v in done] == [
        ("CAM_1", inputs[0], 3, (3, 2)), ("CAM_2", inputs[1], 2, (2, 2))]
    for view in done:
        frames = read_view(tmp_path / "out" / "annot" / f"{view.name}.pkl")
        assert len(frames) == view.num_frames
        np.testing.assert_array_equal(np.stack([f["BBox"] for f in frames]), np.tile([2, 3, 30, 25], (len(frames), 1)))
        np.testing.assert_allclose(np.stack([f["joint_peak"] for f in frames]), view.peak, rtol=1e-6)
        W, likelihood, names, index = read_dlc_csv(tmp_path / "out" / f"{view.name}.csv")
        np.testing.assert_allclose(likelihood, view.peak, rtol=1e-5)
        np.testing.assert_allclose(W, np.stack([f["W_Predictions"] for f in frames]), rtol=1e-5)
        assert names == list(JOINTS.names) and index == [f"img{i}.png" for i in range(view.num_frames)]
    doc = json.loads((tmp_path / "out" / "views.json").read_text())
    assert doc == {"views": {"CAM_1": str(inputs[0]), "CAM_2": str(inputs[1])}, "ckpt": str(ckpt)}
    assert not (tmp_path / "out" / "CAM_1_labeled.mp4").exists()


def test_the_confidence_floor_and_the_whole_frame_without_a_box(tmp_path, ckpt):
    folder = _folder(tmp_path / "a", 2, size=(40, 30))
    for floor in (0.0, 1.01):
        out = tmp_path / f"out{floor}"
        predict_videos(ckpt, [folder], "frames", out, PredictConfig(min_confidence=floor, device="cpu"), progress=False)
        frames = read_view(out / "annot" / "CAM_1.pkl")
        assert [f["confidence"] for f in frames] == [floor == 0.0] * 2
        np.testing.assert_array_equal(frames[0]["BBox"], [0, 0, 39, 29])


def test_bad_inputs_and_settings_are_refused_before_any_work(tmp_path, ckpt):
    with pytest.raises(InputError, match="--batch-size must be >= 1, got 0"):
        PredictConfig(batch_size=0)
    assert PredictConfig(device="cpu").resolved_device() == "cpu"
    folder = _folder(tmp_path / "a", 1)
    with pytest.raises(InputError, match="--video expects video files"):
        check_inputs([folder], "video", tmp_path / "out")
    with pytest.raises(InputError, match="--frames expects folders"):
        check_inputs([folder / "img0.png"], "frames", tmp_path / "out")
    with pytest.raises(InputError, match="must not be inside the input folder"):
        predict_videos(ckpt, [folder], "frames", folder / "out", PredictConfig(device="cpu"), progress=False)
    with pytest.raises(InputError, match="not found"):
        predict_videos(tmp_path / "no.ckpt", [folder], "frames", tmp_path / "out", PredictConfig(), progress=False)
    assert not (tmp_path / "out").exists()
