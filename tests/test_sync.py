"""Sync estimators (mbw.sync): audio lags to the sample, drift, per-frame signal lags, the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.sync import (
    SyncResult,
    audio_drift,
    audio_lag,
    load_sync,
    save_sync,
    sequence_offsets,
    shift_labels,
    signal_lag,
)

RATE = 8000


def claps(seconds: float, at: list[float], rng: np.random.Generator, noise: float = 0.01) -> np.ndarray:
    """A mono track: background noise and a decaying noise burst (a clap) at each time in ``at``."""
    x = noise * rng.normal(size=int(seconds * RATE))
    burst = rng.normal(size=240) * np.exp(-np.arange(240) / 40.0)
    for t in at:
        i = int(round(t * RATE))
        x[i:i + 240] += burst[: len(x) - i]
    return x.astype(np.float32)


def test_audio_lag_is_exact_to_the_sample_with_independent_noise() -> None:
    rng = np.random.default_rng(0)
    world = claps(4.0, [1.3, 2.6], rng, noise=0.0)
    for shift in (0, 1, 777, -2345):
        a = world[max(0, -shift):] + 0.01 * rng.normal(size=len(world) - max(0, -shift))
        b = world[max(0, shift):] + 0.01 * rng.normal(size=len(world) - max(0, shift))
        lag, conf = audio_lag(a.astype(np.float32), b.astype(np.float32), RATE)
        # b started `shift` samples later: its events come `shift` samples earlier
        assert round(lag * RATE) == -shift
        assert conf > 0.3


def test_audio_lag_confidence_is_low_without_a_shared_event() -> None:
    rng = np.random.default_rng(1)
    _, conf = audio_lag(claps(2.0, [0.5], rng), claps(2.0, [], rng), RATE)
    assert conf < 0.3


def test_audio_drift_recovers_a_clock_ratio() -> None:
    rng = np.random.default_rng(2)
    times = [0.5, 1.7, 2.9, 4.1, 5.3, 6.5, 7.7]
    a = claps(8.5, times, rng)
    ratio = 1.002  # b's clock runs 0.2% fast: its events come ever later
    b = claps(8.5 * ratio, [t * ratio + 0.1 for t in times], rng)
    lag, _ = audio_lag(a, b, RATE)
    assert abs(lag - 0.1) < 0.01
    assert audio_drift(a, b, RATE, lag) == pytest.approx(1 / ratio, abs=2e-4)


def test_signal_lag_finds_integer_offsets_both_ways() -> None:
    rng = np.random.default_rng(3)
    world = rng.gamma(1.0, size=200)
    for d in (0, 5, -9):
        a = world[max(0, -d):][:150]
        b = world[max(0, d):][:150] + 0.2 * rng.normal(size=150)
        k, conf = signal_lag(a, b, max_lag=20)
        assert k == d and conf > 0.3  # frame t of b is frame t + d of a


def test_sequence_offsets_and_shifted_labels() -> None:
    sync = SyncResult(reference="CAM_1", offsets={"CAM_2": 4, "CAM_3": -2})
    offs = sequence_offsets(sync, ["CAM_1", "CAM_2", "CAM_3"])
    assert offs == [4, 0, 6]  # CAM_2 started 4 frames late: skip CAM_1's first 4 frames
    W = np.arange(10 * 3 * 1 * 2, dtype=np.float32).reshape(10, 3, 1, 2)
    out = shift_labels(W, offs, 4)
    np.testing.assert_array_equal(out[0, 1], W[0, 1])
    np.testing.assert_array_equal(out[0, 0], W[4, 0])
    np.testing.assert_array_equal(out[3, 2], W[9, 2])
    with pytest.raises(InputError, match="no offset for view CAM_9"):
        sequence_offsets(sync, ["CAM_1", "CAM_9"])


def test_sync_file_round_trip_and_bad_files(tmp_path: Path) -> None:
    res = SyncResult("CAM_1", {"CAM_2": -3}, {"CAM_2": 1.0001}, {"CAM_2": 0.9}, {"CAM_2": "audio"})
    save_sync(res, tmp_path / "s.json")
    assert json.loads((tmp_path / "s.json").read_text())["offsets"] == {"CAM_2": -3}
    assert load_sync(tmp_path / "s.json") == res
    (tmp_path / "b.json").write_text('{"offsets": {"CAM_2": 1.5}}')
    with pytest.raises(InputError, match=r"b.json: invalid sync file"):
        load_sync(tmp_path / "b.json")
    (tmp_path / "c.json").write_text("[1, 2]")
    with pytest.raises(InputError, match=r"c.json: not a sync file"):
        load_sync(tmp_path / "c.json")
