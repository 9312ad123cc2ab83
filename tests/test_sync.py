"""Sync estimators (mbw.sync): audio lags to the sample, drift, per-frame signal lags, the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.sync import (
    SyncResult,
    align_labels,
    audio_drift,
    audio_lag,
    frame_indices,
    load_sync,
    save_sync,
    sequence_offsets,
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
    out = align_labels(W, [o + np.arange(4) for o in offs])[0]  # aligned frame t of view v: its t + offset
    np.testing.assert_array_equal(out[0, 1], W[0, 1])
    np.testing.assert_array_equal(out[0, 0], W[4, 0])
    np.testing.assert_array_equal(out[3, 2], W[9, 2])
    with pytest.raises(InputError, match="no offset for view CAM_9"):
        sequence_offsets(sync, ["CAM_1", "CAM_9"])


def test_frame_indices_apply_offsets_and_rates() -> None:
    sync = SyncResult(reference="CAM_1", offsets={"CAM_2": 4, "CAM_3": -2})
    index = frame_indices(sync, ["CAM_1", "CAM_2", "CAM_3"], [100, 100, 100])
    assert [int(ix[0]) for ix in index] == sequence_offsets(sync, ["CAM_1", "CAM_2", "CAM_3"])
    assert len(index[0]) == 94 and all(np.array_equal(np.diff(ix), np.ones(93)) for ix in index)
    # CAM_2's frame i shows CAM_1's frame 1.02 i + 4 (its clock runs 2% slow); CAM_3 films at 60 fps
    sync.rate = {"CAM_2": 1.02, "CAM_3": 0.5}
    index = frame_indices(sync, ["CAM_1", "CAM_2", "CAM_3"], [100, 100, 300])
    j = index[0]  # CAM_1's frames, from 4
    assert j[0] == 4 and len(j) == 96
    np.testing.assert_array_equal(index[1], np.floor((j - 4) / 1.02 + 0.5))
    np.testing.assert_array_equal(index[2], 2 * (j + 2))
    assert index[1][-1] == 93  # CAM_1's last frame 99 is CAM_2's (99 - 4) / 1.02 = 93.1
    W = np.zeros((300, 3, 1, 2), np.float32)
    out, skipped = align_labels(W, index)
    assert out.shape == (96, 3, 1, 2) and skipped.tolist() == [0, 0, 95]  # slow clock: repeats; 60 fps: skips
    with pytest.raises(InputError, match="no frame is seen by every view"):
        frame_indices(SyncResult("CAM_1", {"CAM_2": 50}), ["CAM_1", "CAM_2"], [40, 40])


def test_sync_file_round_trip_and_bad_files(tmp_path: Path) -> None:
    res = SyncResult("CAM_1", {"CAM_2": -3}, {"CAM_2": 1.0001}, {"CAM_2": 0.9}, {"CAM_2": "audio"})
    save_sync(res, tmp_path / "s.json")
    assert json.loads((tmp_path / "s.json").read_text())["offsets"] == {"CAM_2": -3}
    assert load_sync(tmp_path / "s.json") == res
    (tmp_path / "b.json").write_text('{"offsets": {"CAM_2": 1.5}}')
    with pytest.raises(InputError, match=r"b.json: invalid sync file"):
        load_sync(tmp_path / "b.json")
    (tmp_path / "r.json").write_text('{"offsets": {"CAM_2": 1}, "rate": {"CAM_2": -1}}')
    with pytest.raises(InputError, match=r"r.json: invalid sync file \(rates must be positive"):
        load_sync(tmp_path / "r.json")
    (tmp_path / "c.json").write_text("[1, 2]")
    with pytest.raises(InputError, match=r"c.json: not a sync file"):
        load_sync(tmp_path / "c.json")


# -- sync from 2D tracks -----------------------------------------------------------------------


def _scene_tracks(seed: int, starts: tuple[int, ...], frames: int = 150, noise: float = 1.0,
                  missing: float = 0.15) -> list[np.ndarray]:
    """Each view's 2D tracks of a synthetic scene in its own frame numbers: view ``v`` starts
    ``starts[v]`` frames into the scene; ground truth plus noise, unseen and some other joints NaN."""
    from mbw.synth import generate_scene

    scene = generate_scene(views=len(starts), frames=frames, size=(320, 240), seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for v, s in enumerate(starts):
        W = scene.W[s:, v].astype(np.float64) + rng.normal(0.0, noise, scene.W[s:, v].shape)
        W[~scene.visible[s:, v] | (rng.random(scene.visible[s:, v].shape) < missing)] = np.nan
        out.append(W)
    return out


def test_shape_residuals_small_for_one_shape_large_for_two() -> None:
    from mbw.sync import shape_residuals

    rng = np.random.default_rng(4)
    S = rng.normal(size=(2, 12, 3))  # two different poses
    R = [np.linalg.qr(rng.normal(size=(3, 3)))[0][:2] for _ in range(2)]  # two weak-perspective cameras
    same = np.stack([np.stack([40 * S[0] @ R[0].T, 55 * S[0] @ R[1].T + 7])], 0)  # (1, 2, 12, 2)
    mixed = np.stack([np.stack([40 * S[0] @ R[0].T, 55 * S[1] @ R[1].T + 7])], 0)
    r_same, e_same = shape_residuals(same)
    r_mixed, e_mixed = shape_residuals(mixed)
    assert r_same[0] / e_same[0] < 1e-20 and r_mixed[0] / e_mixed[0] > 1e-3
    few = same.copy()
    few[:, 1, 4:] = np.nan  # 4 joints in both views leave a rank-3 fit nothing to test
    assert np.isnan(shape_residuals(few)[0][0])


def test_shape_residuals_gram_path_matches_the_factorisation() -> None:
    """Joints missing in one view leave the fit (two views): the fast path equals factorize_views."""
    import torch

    from mbw.geometry import factorize_views
    from mbw.sync import shape_residuals

    rng = np.random.default_rng(5)
    W = rng.normal(size=(30, 2, 12, 2)) * 30
    W[rng.random((30, 2, 12)) < 0.2] = np.nan
    res, _ = shape_residuals(W, outlier=None)
    both = np.isfinite(W).all(-1).all(1)
    Wm = np.where(both[:, None, :, None], W, np.nan)
    _, _, _, W_hat = factorize_views(torch.as_tensor(Wm), rank=3)
    ref = np.nansum((Wm - W_hat.numpy()) ** 2, axis=(1, 2, 3))
    ok = np.isfinite(res)
    assert ok.sum() > 20
    np.testing.assert_allclose(res[ok], ref[ok], rtol=1e-8, atol=1e-8)


def test_valley_confidence_is_the_margin_of_the_second_valley() -> None:
    from mbw.sync import valley_confidence

    lags = np.arange(-10, 11)
    cost = np.ones(21)
    cost[12], cost[11], cost[13] = 0.2, 0.6, 0.6  # best valley at lag 2
    cost[3] = 0.5  # a second valley at lag -7, halfway down
    lag, conf = valley_confidence(lags, cost)
    assert lag == 2 and conf == pytest.approx(0.375)  # (0.5 - 0.2) / (median 1 - 0.2)
    cost[3] = 0.2 + 1e-9
    assert valley_confidence(lags, cost)[1] < 1e-6  # two equal valleys: no confidence
    assert valley_confidence(lags, np.ones(21))[1] == 0.0


@pytest.mark.parametrize(("seed", "starts"), [(0, (4, 10, 0)), (1, (12, 0, 5))])
def test_track_offsets_are_exact_on_a_synthetic_scene(seed: int, starts: tuple[int, ...]) -> None:
    """Noisy 2D tracks with missing joints; views started at different frames (no shared event)."""
    from mbw.sync import pair_counts, track_lag, track_offsets

    views = _scene_tracks(seed, starts)
    truth = [s - starts[0] for s in starts[1:]]  # frame i of view v is frame i + d of CAM_1
    offsets, curves = track_offsets(views, max_lag=40)
    assert offsets == truth
    assert all(c.confidence > 0.1 for c in curves)
    alone = track_lag(views[0], views[1], max_lag=40)
    assert abs(alone.lag - truth[0]) <= 1 and len(alone.lags) == 81
    assert max(pair_counts(views[0], views[1], 40).values()) >= 100


def test_track_lag_on_real_data_shifted(shared_data: Path) -> None:
    """Cheetah (AcinoSet, 6 synchronized GoPros, lens distortion): CAM_2 and CAM_4 cut to start
    late/early by known frames; their ground-truth 2D as tracks."""
    from mbw.io.zoo import load_zoo
    from mbw.sync import track_offsets

    W = load_zoo(shared_data / "Cheetah").W_gt[:300].astype(np.float64)  # (N, 6, 20, 2)
    rng = np.random.default_rng(0)
    W = W + rng.normal(0.0, 1.0, W.shape)
    views = [W[9:, 0], W[:, 1], W[17:, 3]]  # CAM_1 starts 9 frames in, CAM_4 17 frames in
    offsets, curves = track_offsets(views, max_lag=60)
    assert offsets == [-9, 8]
    assert all(c.confidence > 0.1 for c in curves)


def test_lag_contrast_is_near_zero_when_every_lag_fits_alike() -> None:
    from mbw.sync import lag_contrast

    rng = np.random.default_rng(0)
    flat = 1.0 + 0.05 * rng.normal(size=101)  # a static animal: every lag fits about as well
    assert lag_contrast(flat) < 0.2
    valley = flat.copy()
    valley[40] = 0.2  # only one lag explains the tracks
    assert lag_contrast(valley) == pytest.approx(1 - 0.2 / np.median(valley))
    assert lag_contrast(np.zeros(5)) == 0.0 and lag_contrast(np.zeros(0)) == 0.0


def test_check_result_refuses_what_cannot_be_trusted_and_says_what_to_do() -> None:
    from mbw.sync import CONFIDENCE_FLOOR, MIN_CONTRAST, check_result, is_trusted

    good = SyncResult("CAM_1", {"CAM_2": 7}, confidence={"CAM_2": 0.8}, method={"CAM_2": "motion"})
    check_result(good, "root")
    assert is_trusted(good)
    weak = SyncResult("CAM_1", {"CAM_2": 118}, confidence={"CAM_2": 0.03}, method={"CAM_2": "motion"})
    with pytest.raises(InputError) as e:
        check_result(weak, "root")
    msg = str(e.value)
    assert msg.startswith("root: cannot tell the offset of CAM_2 from motion (best guess +118 frames")
    assert f"below {CONFIDENCE_FLOOR['motion']:g}" in msg and "mbw track" in msg and "--tracks" in msg
    static = SyncResult("CAM_1", {"CAM_2": 58, "CAM_3": 1}, confidence={"CAM_2": 0.81, "CAM_3": 0.9},
                        method={"CAM_2": "tracks", "CAM_3": "tracks"}, contrast={"CAM_2": 0.1, "CAM_3": 0.9})
    assert not is_trusted(static)  # a high confidence does not help when every offset fits alike
    with pytest.raises(InputError, match=f"CAM_2 from tracks .*only 10% better .*needs {100 * MIN_CONTRAST:.0f}%"):
        check_result(static)
    assert "\n" not in msg
