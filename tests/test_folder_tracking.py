"""Tracking an MBW-Zoo folder: candidates near the truth, views of different lengths each on their
own, boxes from the settings, bad folders and settings refused before any tracking."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mbw.errors import ConfigError, InputError
from mbw.folder_tracking import TrackConfig, TrackPaths, check_no_extra_views, track_folder
from mbw.io.zoo import make_frames, read_view, save_zoo
from mbw.tracking import FlowConfig

P, H, W = 4, 72, 96
SHIFTS = [(1.0, 0.0), (0.0, 1.0)]  # px per frame, per view


def _folder(root: Path, lengths: list[int], views: list[int]) -> np.ndarray:
    """Views ``views`` (of SHIFTS) of a textured image moving 1 px per frame, ``lengths[k]`` frames
    each, labeled on their first and last frame; returns the true (N, V, P, 2) keypoints."""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.random((H + 40, W + 40, 3)).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    start = rng.uniform([25, 20], [60, 45], (P, 2))
    truth = np.full((max(lengths), len(views), P, 2), np.nan)
    labels = np.full_like(truth, np.nan)
    for k, (shift, length) in enumerate(zip(np.array(SHIFTS)[views], lengths, strict=True)):
        (root / "images" / f"CAM_{k + 1}").mkdir(parents=True)
        steps = np.arange(length)[:, None] * shift  # (L, 2) x, y moved by frame i
        truth[:length, k] = start + steps[:, None]
        labels[[0, length - 1], k] = truth[[0, length - 1], k]
        for i, (dx, dy) in enumerate(steps.astype(int)):
            moved = np.roll(tex, (dy, dx), axis=(0, 1))[20:20 + H, 20:20 + W]
            cv2.imwrite(str(root / "images" / f"CAM_{k + 1}" / f"{i:04d}.png"), moved[..., ::-1])
    save_zoo(root / "annot", [f"CAM_{k + 1}" for k in range(len(views))], make_frames(labels))
    return truth


def _pred(root: Path, k: int) -> np.ndarray:
    return np.stack([f["W_Predictions"] for f in read_view(root / "annot" / f"CAM_{k + 1}.pkl")])


def test_views_of_different_lengths_are_each_tracked_on_their_own(tmp_path):
    both = tmp_path / "both"
    gt = _folder(both, [12, 9], [0, 1])
    done = track_folder(TrackPaths(both, tmp_path / "out"), TrackConfig(), progress=False)
    assert done.manual.shape == (12, 2) and int(done.manual.sum()) == 4
    assert done.folder == tmp_path / "out" / "annot" and len(done.files) == 2
    assert np.abs(_pred(tmp_path / "out", 0) - gt[:, 0]).max() < 0.5
    second = _pred(tmp_path / "out", 1)
    assert np.abs(second[:9] - gt[:9, 1]).max() < 0.5 and np.isnan(second[9:]).all()  # past its video: none
    assert not done.confidence[9:, 1].any() and done.confidence[:9].all()
    # the second view alone, in a folder of its own, gets the same tracks: flow never crosses views
    alone = tmp_path / "alone"
    _folder(alone, [9], [1])
    track_folder(TrackPaths(alone, tmp_path / "out_alone"), TrackConfig(), progress=False)
    np.testing.assert_array_equal(_pred(tmp_path / "out_alone", 0), second[:9])


def test_boxes_follow_the_padding_setting(tmp_path):
    _folder(tmp_path / "in", [10, 10], [0, 1])
    for pad in (0.0, 0.5):
        out = tmp_path / f"out{pad}"
        track_folder(TrackPaths(tmp_path / "in", out), TrackConfig(box_pad=pad, box_window=1), progress=False)
        box = np.stack([f["BBox"] for f in read_view(out / "annot" / "CAM_1.pkl")])
        pred = _pred(out, 0)
        lo, hi = pred.min(1), pred.max(1)  # (N, 2): larger than 8 px, nowhere near the image's edges
        margin = pad * (hi - lo).max(-1)[:, None]
        np.testing.assert_allclose(box, np.concatenate([lo - margin, hi + margin], -1), atol=1e-3)


def test_bad_folders_and_settings_are_refused_before_any_tracking(tmp_path):
    with pytest.raises(InputError, match="input folder not found"):
        TrackPaths(tmp_path / "nothing", tmp_path / "out")
    root = tmp_path / "in"
    _folder(root, [6, 6], [0, 1])
    with pytest.raises(InputError, match="must not be inside the input folder"):
        TrackPaths(root, root / "out")
    with pytest.raises(ConfigError, match="box_window must be at least 1"):
        TrackConfig(box_window=0)
    paths = TrackPaths(root, tmp_path / "out")
    with pytest.raises(InputError, match="RAFT weights file not found"):
        track_folder(paths, TrackConfig(flow=FlowConfig(backend="raft", weights=str(tmp_path / "no.pth"))))
    (root / "images" / "CAM_3").mkdir()
    with pytest.raises(InputError, match="view CAM_3 has frames but no annotation file"):
        check_no_extra_views(root / "images", root / "annot", ["CAM_1", "CAM_2"])
    with pytest.raises(InputError, match="CAM_3"):
        track_folder(paths, TrackConfig())
    assert not (tmp_path / "out").exists()
