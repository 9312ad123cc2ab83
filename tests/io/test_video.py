"""Tests for frame-exact video (mbw.io.video): a variable-frame-rate H.264 file whose frames
carry their own index as a binary colour code, read back in every order."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.frames import VideoSource
from mbw.io.video import VideoReader, build_index, read_audio, write_video

W, H, BITS = 64, 32, 8


def coded_frame(i: int) -> np.ndarray:
    """(H, W, 3) uint8: ``i`` as 8 vertical stripes, black for 0 and white for 1 (MSB first)."""
    img = np.zeros((H, W, 3), np.uint8)
    for b in range(BITS):
        if (i >> (BITS - 1 - b)) & 1:
            img[:, b * (W // BITS):(b + 1) * (W // BITS)] = 255
    return img


def decode_index(img: np.ndarray) -> int:
    s = W // BITS
    bits = [img[4:-4, b * s + 2:(b + 1) * s - 2].mean() > 127 for b in range(BITS)]
    return int(sum(int(v) << (BITS - 1 - b) for b, v in enumerate(bits)))


def vfr_times(n: int, seed: int = 0) -> np.ndarray:
    """(n,) seconds: frame gaps drawn from 8-120 ms, like a phone dropping and doubling frames."""
    gaps = np.random.default_rng(seed).choice([0.008, 0.016, 0.033, 0.033, 0.033, 0.050, 0.120], n - 1)
    return np.concatenate([[0.0], np.cumsum(gaps)])


@pytest.fixture(scope="module")
def vfr_video(tmp_path_factory) -> tuple[Path, np.ndarray]:
    n = 120
    times = vfr_times(n)
    path = tmp_path_factory.mktemp("vfr") / "phone.mp4"
    write_video(path, (coded_frame(i) for i in range(n)), fps=30, times=times, gop=10)
    return path, times


def test_index_has_every_frame_with_its_time(vfr_video) -> None:
    path, times = vfr_video
    index = build_index(path)
    assert len(index) == len(times)
    np.testing.assert_allclose(index.times - index.times[0], times, atol=1e-4)
    assert index.keyframe[0] and 5 <= index.keyframe.sum() <= 30  # keyframes every ~10 frames
    assert build_index(path) is index  # indexed once per file


def test_every_random_access_is_exact(vfr_video) -> None:
    path, _ = vfr_video
    reader = VideoReader(path)
    n = len(reader)
    order = np.random.default_rng(1).permutation(n)
    got = [decode_index(reader[int(i)]) for i in order]
    assert got == [int(i) for i in order]
    # each seek lands on the frame's own keyframe (not one group early): with a keyframe every
    # 10 frames a random access decodes 5.5 frames on average
    assert reader.decoded / n < 7
    # sequential, backwards and repeated reads
    assert [decode_index(reader[i]) for i in range(n)] == list(range(n))
    assert [decode_index(reader[i]) for i in range(n - 1, -1, -7)] == list(range(n - 1, -1, -7))
    assert decode_index(reader[5]) == 5 and decode_index(reader[5]) == 5


def test_sequential_reads_do_not_seek_and_skips_within_a_gop_decode_forward(vfr_video) -> None:
    path, _ = vfr_video
    reader = VideoReader(path)
    for i in range(40):
        reader[i]
    assert reader.seeks == 1  # only the first read positions the decoder
    key = np.flatnonzero(reader.index.keyframe)
    a = int(key[3]) + 1
    reader[a]
    before = reader.seeks
    reader[a + 2]  # no keyframe in between: decode forward, no seek
    assert reader.seeks == before


def test_video_source_is_frame_exact_and_pickles(vfr_video) -> None:
    path, times = vfr_video
    src = VideoSource(path, cache_size=0)
    assert len(src) == len(times) and src.size == (W, H)
    np.testing.assert_allclose(src.times - src.times[0], times, atol=1e-4)
    assert abs(src.fps - (len(times) - 1) / times[-1]) < 1e-3
    clone = pickle.loads(pickle.dumps(src))
    assert clone._reader._container is None
    for i in (77, 3, 119, 0, 60):
        assert decode_index(clone[i]) == i


def test_written_video_is_h264_yuv420p_and_odd_sizes_are_padded(tmp_path: Path) -> None:
    import av

    path = write_video(tmp_path / "odd.mp4", [np.full((21, 31, 3), 90, np.uint8)] * 4, fps=10)
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        assert s.codec_context.name == "h264" and s.codec_context.pix_fmt == "yuv420p"
        assert (s.codec_context.width, s.codec_context.height) == (32, 22)


def test_audio_round_trip(tmp_path: Path) -> None:
    rate = 8000
    audio = np.zeros(rate, np.float32)
    audio[4000:4080] = 0.8  # a click at 0.5 s
    path = write_video(tmp_path / "a.mp4", [coded_frame(i) for i in range(30)], fps=30, audio=audio,
                       audio_rate=rate)
    got, start = read_audio(path, rate)
    peak = int(np.argmax(np.abs(got))) / rate + start
    assert abs(peak - 0.5) < 0.02
    assert read_audio(write_video(tmp_path / "b.mp4", [coded_frame(0)] * 3)) is None


def test_truncated_h264_fails_on_opening(vfr_video, tmp_path: Path) -> None:
    path = tmp_path / "cut.mp4"
    data = vfr_video[0].read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as e:
        VideoSource(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)
