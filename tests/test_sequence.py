"""Tests for MultiViewSequence (alignment, construction, errors) and validate_labels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.frames import ArraySource, ImageFolderSource, VideoSource
from mbw.sequence import MultiViewSequence, validate_labels
from mbw.skeleton import Skeleton

W, H = 16, 12


def _write_view(folder: Path, n: int, base: int = 0) -> Path:
    """Images whose red channel is 10 * (base + i), so tests can tell frames apart."""
    folder.mkdir(parents=True)
    for i in range(n):
        img = np.full((H, W, 3), 10 * (base + i), np.uint8)
        cv2.imwrite(str(folder / f"{i:04d}.png"), img)
    return folder


def _id(img: np.ndarray) -> int:
    return int(img[0, 0, 0]) // 10


def test_from_folder_natural_order_and_frames(tmp_path: Path) -> None:
    for k in (1, 2, 10):
        _write_view(tmp_path / f"CAM_{k}", 4, base=k)
    (tmp_path / "other").mkdir()
    seq = MultiViewSequence.from_folder(tmp_path)
    assert seq.view_names == ["CAM_1", "CAM_2", "CAM_10"]
    assert seq.num_views == 3 and seq.num_frames == 4 and len(seq) == 4
    assert seq.image_size(2) == (W, H)
    img = seq.frame(2, 3)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8 and _id(img) == 13
    with pytest.raises(IndexError):
        seq.frame(0, 4)
    with pytest.raises(IndexError):
        seq.frame(3, 0)


def test_from_folder_with_videos(tmp_path: Path) -> None:
    for k in (1, 2):
        writer = cv2.VideoWriter(str(tmp_path / f"CAM_{k}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
        for i in range(6):
            writer.write(np.full((H, W, 3), 30 * i, np.uint8))
        writer.release()
    seq = MultiViewSequence.from_folder(tmp_path)
    assert seq.view_names == ["CAM_1", "CAM_2"] and seq.num_frames == 6
    assert isinstance(seq.sources[0], VideoSource)
    assert abs(int(seq.frame(1, 4)[..., 0].mean()) - 120) <= 3


def test_offsets_and_trim(tmp_path: Path) -> None:
    a = _write_view(tmp_path / "a", 10)
    b = _write_view(tmp_path / "b", 8)
    with pytest.raises(InputError) as e:
        MultiViewSequence.from_paths([a, b])
    msg = str(e.value)
    assert "\n" not in msg and str(b) in msg and "a: 10, b: 8" in msg and "offsets" in msg
    seq = MultiViewSequence.from_paths([a, b], offsets=[2, 0])
    assert seq.num_frames == 8 and seq.view_names == ["a", "b"]
    assert _id(seq.frame(0, 0)) == 2 and _id(seq.frame(1, 0)) == 0
    seq = MultiViewSequence.from_paths([a, b], num_frames=5)
    assert seq.num_frames == 5
    with pytest.raises(InputError, match="fewer than num_frames=9"):
        MultiViewSequence.from_paths([a, b], num_frames=9)
    with pytest.raises(InputError, match="nothing left after offset 8"):
        MultiViewSequence.from_paths([a, b], offsets=[0, 8])
    with pytest.raises(InputError, match="negative"):
        MultiViewSequence.from_paths([a, b], offsets=[-1, 0])


def test_from_paths_default_names_when_stems_repeat(tmp_path: Path) -> None:
    a = _write_view(tmp_path / "x" / "imgs", 2)
    b = _write_view(tmp_path / "y" / "imgs", 2)
    seq = MultiViewSequence.from_paths([a, b])
    assert seq.view_names == ["CAM_1", "CAM_2"]


def test_missing_view_folder(tmp_path: Path) -> None:
    _write_view(tmp_path / "CAM_1", 3)
    with pytest.raises(InputError) as e:
        MultiViewSequence.from_folder(tmp_path, view_names=["CAM_1", "CAM_2"])
    assert str(tmp_path / "CAM_2") in str(e.value) and "not found" in str(e.value)
    with pytest.raises(InputError, match="images folder not found"):
        MultiViewSequence.from_folder(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no CAM_<k>"):
        MultiViewSequence.from_folder(tmp_path / "empty")


def test_empty_view(tmp_path: Path) -> None:
    _write_view(tmp_path / "CAM_1", 3)
    (tmp_path / "CAM_2").mkdir()
    with pytest.raises(InputError) as e:
        MultiViewSequence.from_folder(tmp_path)
    assert str(tmp_path / "CAM_2") in str(e.value) and "empty view" in str(e.value)


def test_sequence_from_sources_directly(tmp_path: Path) -> None:
    srcs = [ImageFolderSource(_write_view(tmp_path / f"v{k}", 3)) for k in range(2)]
    seq = MultiViewSequence(srcs, ["left", "right"])
    assert seq.view_names == ["left", "right"] and seq.num_frames == 3
    assert MultiViewSequence(srcs).view_names == ["CAM_1", "CAM_2"]


# -- validate_labels ----------------------------------------------------------------------


@pytest.fixture
def seq(tmp_path: Path) -> MultiViewSequence:
    for k in (1, 2):
        _write_view(tmp_path / "images" / f"CAM_{k}", 5)
    return MultiViewSequence.from_folder(tmp_path / "images")


def _labels(n: int = 5, p: int = 3) -> tuple[np.ndarray, np.ndarray]:
    labels = np.full((n, 2, p, 2), np.nan, np.float32)
    labels[0, :, :3] = [[1, 1], [5, 5], [W - 1, H - 1]]  # broadcast to both views
    labels[3] = 8.0
    manual = np.zeros((n, 2), bool)
    manual[[0, 3]] = True
    return labels, manual


def test_validate_labels_accepts_good_labels(seq: MultiViewSequence) -> None:
    W, manual = _labels()
    W[0, 0, 0] = [-0.5, H + 0.5]  # within the tolerance
    validate_labels(seq, W, manual, "labels.pkl", Skeleton.generic(3))


def test_validate_labels_joint_count(seq: MultiViewSequence) -> None:
    W, manual = _labels(p=3)
    with pytest.raises(InputError, match=r"^labels.pkl: labels have 3 joints but the skeleton has 4$"):
        validate_labels(seq, W, manual, "labels.pkl", Skeleton.generic(4))


def test_validate_labels_outside_image(seq: MultiViewSequence) -> None:
    W, manual = _labels()
    W[3, 1, 2] = [40.0, 3.0]
    with pytest.raises(InputError) as e:
        validate_labels(seq, W, manual, "labels.pkl")
    msg = str(e.value)
    assert msg.startswith("labels.pkl: frame 3, view CAM_2, joint 2") and "outside the 16x12 image" in msg


def test_validate_labels_view_without_manual_labels(seq: MultiViewSequence) -> None:
    W, manual = _labels()
    manual[:, 1] = False
    with pytest.raises(InputError, match=r"^labels.pkl: view CAM_2 has no manual labels"):
        validate_labels(seq, W, manual, "labels.pkl")
    W, manual = _labels()
    W[:, 0] = np.nan  # flagged manual but nothing labeled
    with pytest.raises(InputError, match="view CAM_1 has no manual labels"):
        validate_labels(seq, W, manual, "labels.pkl")


def test_validate_labels_frame_beyond_video(seq: MultiViewSequence) -> None:
    W, manual = _labels(n=7)
    validate_labels(seq, W, manual, "labels.pkl")  # extra rows are unlabeled: fine
    W[6, 0] = 4.0
    with pytest.raises(InputError, match=r"frame 6 of view CAM_1 is labeled but the video has only 5 frames"):
        validate_labels(seq, W, manual, "labels.pkl")


def test_validate_labels_view_count(seq: MultiViewSequence) -> None:
    W, manual = _labels()
    with pytest.raises(InputError, match="labels have 1 views but the video has 2"):
        validate_labels(seq, W[:, :1], manual[:, :1], "labels.pkl")


def test_a_sequence_of_frames_already_in_memory():
    frames = [[np.full((4, 6, 3), i + 10 * v, np.uint8) for i in range(3)] for v in range(2)]
    seq = MultiViewSequence([ArraySource(f) for f in frames])
    assert (seq.num_views, seq.num_frames, seq.image_size(1)) == (2, 3, (6, 4))
    assert seq.view_names == ["CAM_1", "CAM_2"]
    assert seq.frame(1, 2)[0, 0, 0] == 12
