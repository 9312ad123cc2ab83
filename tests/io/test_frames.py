"""Tests for lazy frame sources (mbw.io.frames): image folders, videos, cache, bad files."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.frames import ImageFolderSource, VideoSource, open_source, read_image

W, H = 32, 24


def _frame(i: int) -> np.ndarray:
    """A (H, W, 3) RGB frame whose mean colour encodes ``i`` (survives video compression)."""
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = 10 * (i % 25)
    img[..., 1] = 200 - 8 * (i % 25)
    img[..., 2] = 128
    return img


def write_images(folder: Path, n: int, ext: str = ".png") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"img{i}{ext}"), cv2.cvtColor(_frame(i), cv2.COLOR_RGB2BGR))
    return folder


def write_video(path: Path, n: int) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    assert writer.isOpened()
    for i in range(n):
        writer.write(cv2.cvtColor(_frame(i), cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def _index_of(img: np.ndarray) -> int:
    return int(round(float(img[..., 0].mean()) / 10))


def test_image_folder_natural_order_rgb_and_size(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "CAM_1", 12)
    (folder / "notes.txt").write_text("ignored")
    src = ImageFolderSource(folder)
    assert len(src) == 12 and src.size == (W, H) and src.path == folder
    assert [p.name for p in src.files[:3]] == ["img0.png", "img1.png", "img2.png"]
    assert src.files[-1].name == "img11.png"  # natural sort: img11 after img2
    img = src[11]
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img, _frame(11))  # PNG is lossless and RGB order kept
    np.testing.assert_array_equal(src[-1], src[11])
    with pytest.raises(IndexError):
        src[12]


def test_cache_is_small_and_returns_copies(tmp_path: Path) -> None:
    src = ImageFolderSource(write_images(tmp_path / "v", 10), cache_size=3)
    for i in range(10):
        src[i]
    assert list(src._cache) == [7, 8, 9]
    a = src[8]
    a[:] = 0  # mutating a returned frame does not corrupt the cache
    np.testing.assert_array_equal(src[8], _frame(8))
    assert list(src._cache)[-1] == 8  # most recently used moves to the end


def test_unreadable_image_names_the_file(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "v", 3, ".jpg")
    bad = folder / "img1.jpg"
    bad.write_bytes(bad.read_bytes()[:20])  # truncated JPEG
    src = ImageFolderSource(folder)
    src[0]
    with pytest.raises(InputError) as e:
        src[1]
    msg = str(e.value)
    assert "\n" not in msg and str(bad) in msg and "unreadable image" in msg
    with pytest.raises(InputError, match="img1.jpg"):
        read_image(bad)


def test_image_of_a_different_size_is_an_error(tmp_path: Path) -> None:
    folder = write_images(tmp_path / "v", 2)
    cv2.imwrite(str(folder / "img2.png"), np.zeros((5, 5, 3), np.uint8))
    src = ImageFolderSource(folder)
    with pytest.raises(InputError, match=r"img2.png: image is 5x5"):
        src[2]


def test_empty_or_missing_folder(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty view"):
        ImageFolderSource(tmp_path / "empty")
    with pytest.raises(InputError, match="not found"):
        ImageFolderSource(tmp_path / "missing")


def test_video_random_and_sequential_access(tmp_path: Path) -> None:
    src = VideoSource(write_video(tmp_path / "CAM_1.avi", 15), cache_size=2)
    assert len(src) == 15 and src.size == (W, H)
    # sequential
    assert [_index_of(src[i]) for i in range(15)] == list(range(15))
    # random (seeks), repeated and backwards
    for i in (7, 3, 14, 0, 3, 12, 13):
        img = src[i]
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert _index_of(img) == i
    assert len(src._cache) <= 2


def test_video_source_pickles_without_the_capture(tmp_path: Path) -> None:
    src = VideoSource(write_video(tmp_path / "v.avi", 5))
    src[2]
    clone = pickle.loads(pickle.dumps(src))
    assert clone._reader._container is None and not clone._cache
    assert _index_of(clone[4]) == 4


def test_truncated_video_is_an_input_error(tmp_path: Path) -> None:
    path = write_video(tmp_path / "v.avi", 40)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError) as e:
        VideoSource(path)  # fails on opening, before any frame is asked for
    assert str(path) in str(e.value) and "\n" not in str(e.value)
    assert "truncated" in str(e.value)


def test_a_file_the_demuxer_will_not_seek_is_an_input_error(tmp_path: Path) -> None:
    """A PNG signature named .mp4 (found by the fuzz suite): FFmpeg refuses the seek with EPERM."""
    path = tmp_path / "v.mp4"
    path.write_bytes(b"\x89PNG\r\n\x1a\n")
    with pytest.raises(InputError) as e:
        VideoSource(path, cache_size=0)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_damaged_video_fails_on_opening(tmp_path: Path) -> None:
    """The header still says 40 frames, but the later ones cannot be decoded."""
    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (W, H))
    rng = np.random.default_rng(0)
    for _ in range(40):
        writer.write(rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    writer.release()
    data = bytearray(path.read_bytes())
    a, b = int(len(data) * 0.5), int(len(data) * 0.9)
    data[a:b] = bytes(b - a)
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=r"v.avi: truncated or corrupt video: the header says 40 frames"):
        VideoSource(path)


def test_garbage_video_is_an_input_error(tmp_path: Path) -> None:
    path = tmp_path / "v.mp4"
    path.write_bytes(b"not a video at all" * 10)
    with pytest.raises(InputError, match="v.mp4"):
        VideoSource(path)


def test_open_source_dispatch(tmp_path: Path) -> None:
    assert isinstance(open_source(write_images(tmp_path / "imgs", 2)), ImageFolderSource)
    assert isinstance(open_source(write_video(tmp_path / "v.avi", 3)), VideoSource)
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(InputError, match="unknown file type"):
        open_source(tmp_path / "x.txt")
    with pytest.raises(InputError, match="not found"):
        open_source(tmp_path / "nothing")
