"""``mbw sync`` on synthetic scenes with known offsets: H.264 videos sharing a clap on their audio
tracks (offsets exact), frame folders without audio where one view starts late (motion energy,
within one frame; 2D tracks, exact), and the DataModule taking the result as ``--data.sync``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from mbw.cli import main
from mbw.io.frames import ImageFolderSource
from mbw.io.video import write_video

FPS, RATE, N = 30, 8000, 90


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    from mbw.synth import generate_scene, write_scene

    out = tmp_path_factory.mktemp("sync") / "scene"
    write_scene(generate_scene(views=3, frames=N, size=(96, 72), seed=3, label_fraction=0.1), out)
    return out


def _frames(scene: Path, view: int) -> list[np.ndarray]:
    return list(ImageFolderSource(scene / "images" / f"CAM_{view}"))


def _clap_track(rng: np.random.Generator) -> np.ndarray:
    x = 0.01 * rng.normal(size=N * RATE // FPS)
    burst = rng.normal(size=200) * np.exp(-np.arange(200) / 30.0)
    for t in (1.1, 2.2):
        i = int(t * RATE)
        x[i:i + 200] += 0.5 * burst
    return x


@pytest.mark.parametrize("late", [(0, 7, 0), (5, 0, 12)])
def test_audio_clap_gives_exact_offsets(scene, tmp_path, capsys, late) -> None:
    """View k's recording starts late[k] frames into the scene (its video and audio both)."""
    rng = np.random.default_rng(0)
    world = _clap_track(rng)
    root = tmp_path / "root"
    (root / "images").mkdir(parents=True)
    for k, start in enumerate(late):
        audio = world[start * RATE // FPS:] + 0.005 * rng.normal(size=len(world) - start * RATE // FPS)
        write_video(root / "images" / f"CAM_{k + 1}.mp4", _frames(scene, k + 1)[start:], fps=FPS,
                    audio=audio.astype(np.float32), audio_rate=RATE)
    assert main(["sync", str(root), "--out", str(tmp_path / "sync.json")]) == 0
    table = capsys.readouterr().out
    doc = json.loads((tmp_path / "sync.json").read_text())
    # frame i of CAM_k shows the instant of frame i + d of CAM_1: d = late[k] - late[0]
    assert doc["offsets"] == {f"CAM_{k + 1}": late[k] - late[0] for k in (1, 2)}
    assert all(c > 0.3 for c in doc["confidence"].values()) and set(doc["method"].values()) == {"audio"}
    assert all(abs(r - 1) < 1e-3 for r in doc["rate"].values())
    assert "| CAM_2 |" in table and "confidence" in table


def test_motion_energy_on_frame_folders_with_a_late_view(scene, tmp_path, capsys) -> None:
    """No audio: frame folders. The scene's lights flash at a few instants (a visual clap);
    CAM_2 starts 6 frames late, CAM_3 4 frames early (CAM_1 misses its first 4)."""
    gain = np.ones(N)
    for s in (20, 47, 71):
        gain[s:s + 2] = 1.5
    root = tmp_path / "root"
    starts = {1: 4, 2: 10, 3: 0}
    for k, start in starts.items():
        d = root / "images" / f"CAM_{k}"
        d.mkdir(parents=True)
        for j, img in enumerate(_frames(scene, k)[start:]):
            i = start + j
            out = np.clip(img.astype(np.float32) * gain[i], 0, 255).astype(np.uint8)
            cv2.imwrite(str(d / f"{j:04d}.png"), cv2.cvtColor(out, cv2.COLOR_RGB2BGR))
    assert main(["sync", str(root), "--out", str(tmp_path / "sync.json")]) == 0
    doc = json.loads((tmp_path / "sync.json").read_text())
    assert abs(doc["offsets"]["CAM_2"] - 6) <= 1 and abs(doc["offsets"]["CAM_3"] + 4) <= 1
    assert set(doc["method"].values()) == {"motion"}


def test_motion_that_cannot_tell_the_offset_writes_nothing(tmp_path, capsys) -> None:
    """No audio, no labels, and frames whose only change is sensor noise (nothing moves): the
    image motion cannot tell the offset, so nothing is written, exit 2, with what to do."""
    rng = np.random.default_rng(0)
    root = tmp_path / "root"
    for k in (1, 2):
        d = root / "images" / f"CAM_{k}"
        d.mkdir(parents=True)
        base = rng.integers(40, 200, (36, 48, 3))
        for j in range(N):
            img = np.clip(base + rng.normal(0, 3, base.shape), 0, 255).astype(np.uint8)
            cv2.imwrite(str(d / f"{j:04d}.png"), img)
    out = tmp_path / "sync.json"
    assert main(["sync", str(root), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mbw: error: {root}: cannot tell the offset of CAM_2 from motion") and "\n" not in err
    assert "nothing written" in err and f"mbw track --input {root} --output TRACKS" in err
    assert f"mbw sync {root} --tracks TRACKS" in err
    assert not out.exists() and not list(tmp_path.glob(".sync.json*"))


def test_datamodule_applies_the_sync_file(scene, tmp_path) -> None:
    """An MBW-Zoo folder whose CAM_2 starts 5 frames late (labels in its own frame numbers):
    with --data.sync the aligned frames and labels are the same instants in both views."""
    from mbw.datamodules.zoo import MBWZooDataModule
    from mbw.io.zoo import load_zoo, make_frames, save_zoo

    root = tmp_path / "late"
    shutil.copytree(scene, root)
    shutil.rmtree(root / "images" / "CAM_3")
    (root / "annot" / "CAM_3.pkl").unlink()
    files = sorted((root / "images" / "CAM_2").iterdir())
    for f in files[:5]:
        f.unlink()
    for j, f in enumerate(files[5:]):
        f.rename(f.with_name(f"x{j:04d}{f.suffix}"))
    zoo = load_zoo(root / "annot")
    W = zoo.W_gt.copy()
    W[:, 1] = np.concatenate([zoo.W_gt[5:, 1], np.full((5, *W.shape[2:]), np.nan, np.float32)])
    save_zoo(root / "annot", zoo.view_names, make_frames(W))
    (tmp_path / "sync.json").write_text(json.dumps({"offsets": {"CAM_2": 5}}))
    dm = MBWZooDataModule(root=root, sync=str(tmp_path / "sync.json"))
    dm.setup()
    assert dm.sequence.offsets == [5, 0] and dm.sequence.num_frames == N - 5
    np.testing.assert_array_equal(dm.sequence.frame(1, 0), _frames(scene, 2)[5])
    np.testing.assert_array_equal(dm.sequence.frame(0, 0), _frames(scene, 1)[5])
    np.testing.assert_array_equal(dm.W_manual[:, 1], zoo.W_gt[5:, 1])  # labels follow their frames


def _drifting_root(scene: Path, out: Path, rate: float, d: int) -> tuple[Path, np.ndarray, np.ndarray]:
    """CAM_1 as rendered; CAM_2's own frame i shows the scene's frame round(rate * i + d) (a
    clock running slow against CAM_1's, started d frames late). Dense labels (the ground truth)
    in each view's own frame numbers. Returns the root, the ground truth W and CAM_2's instants."""
    from mbw.io.zoo import make_frames, save_zoo

    out.mkdir(parents=True)
    shutil.copytree(scene / "images" / "CAM_1", out / "images" / "CAM_1")
    gt = np.load(scene / "ground_truth.npz")["W"][:, :2]  # (N, 2, P, 2)
    files = sorted((scene / "images" / "CAM_2").iterdir())
    shows = np.floor(rate * np.arange(N) + d + 0.5).astype(int)
    shows = shows[shows < N]
    (out / "images" / "CAM_2").mkdir()
    for i, s in enumerate(shows):
        shutil.copyfile(files[s], out / "images" / "CAM_2" / f"{i:04d}{files[s].suffix}")
    W = np.full_like(gt, np.nan)
    W[:, 0] = gt[:, 0]
    W[: len(shows), 1] = gt[shows, 1]
    save_zoo(out / "annot", ["CAM_1", "CAM_2"], make_frames(W))
    shutil.copyfile(scene / "skeleton.json", out / "skeleton.json")
    return out, gt, shows


def test_datamodules_apply_the_rate_of_the_sync_file(scene, tmp_path) -> None:
    """CAM_2 drifts 5% against CAM_1: with the rate, aligned frame t of CAM_2 shows CAM_1's
    instant t (to the frame) and its labels follow; with the offset alone it would be 4 frames off."""
    from mbw.datamodules.dlc import DeepLabCutDataModule
    from mbw.datamodules.zoo import MBWZooDataModule
    from mbw.io.dlc import write_dlc_csv
    from mbw.io.zoo import load_zoo

    root, gt, shows = _drifting_root(scene, tmp_path / "drift", rate=1.05, d=3)
    (tmp_path / "sync.json").write_text(json.dumps({"offsets": {"CAM_2": 3}, "rate": {"CAM_2": 1.05}}))
    dm = MBWZooDataModule(root=root, sync=str(tmp_path / "sync.json"))
    dm.setup()
    seq = dm.sequence
    t = np.arange(seq.num_frames)
    assert seq.offsets == [3, 0] and seq.num_frames == 87  # CAM_1 frames 3..89
    instant = shows[seq.frame_index[1]]  # the scene frame CAM_2 shows at aligned t
    np.testing.assert_array_equal(seq.frame_index[0], t + 3)
    assert np.abs(instant - (t + 3)).max() <= 1
    assert np.abs(shows[np.minimum(t, len(shows) - 1)] - (t + 3)).max() >= 4  # offsets only: drifted
    np.testing.assert_array_equal(seq.frame(1, 60), _frames(scene, 2)[instant[60]])
    np.testing.assert_allclose(dm.W_manual[:, 1], gt[instant, 1], atol=1e-4)  # labels follow their frames
    np.testing.assert_allclose(dm.W_manual[:, 0], gt[t + 3, 0], atol=1e-4)

    # DeepLabCut CSVs in each view's own frame numbers, on frame folders: the same alignment
    zoo = load_zoo(root / "annot")
    names = list(zoo.view_names)
    csvs = []
    for v, name in enumerate(names):
        csvs.append(str(tmp_path / f"{name}.csv"))
        rows = np.flatnonzero(np.isfinite(zoo.W_gt[:, v]).all(-1).any(-1))[::7]  # a few labeled frames
        write_dlc_csv(csvs[-1], zoo.W_gt[rows, v], None, [f"j{k}" for k in range(zoo.num_joints)],
                      index=[f"labeled-data/{name}/img{r:04d}.png" for r in rows])
    dlc = DeepLabCutDataModule(videos=[str(root / "images" / n) for n in names], labels=csvs,
                               sync=str(tmp_path / "sync.json"))
    dlc.setup()
    np.testing.assert_array_equal(dlc.sequence.frame_index[1], seq.frame_index[1])
    got = np.isfinite(dlc.W_manual[:, 1]).all(-1).any(-1)
    assert got.sum() >= 8
    np.testing.assert_allclose(dlc.W_manual[got, 1], gt[instant[got], 1], atol=1e-2)


def test_bad_sync_inputs_are_one_line(scene, tmp_path, capsys) -> None:
    assert main(["sync", str(scene), "--method", "audio", "--out", str(tmp_path / "s.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "CAM_1: no audio track" in err and "\n" not in err
    one = tmp_path / "one" / "images"
    shutil.copytree(scene / "images" / "CAM_1", one / "CAM_1")
    assert main(["sync", str(tmp_path / "one"), "--out", str(tmp_path / "s.json")]) == 2
    assert "needs at least two views" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()


# -- from 2D tracks ------------------------------------------------------------------------------

STARTS = {1: 4, 2: 10, 3: 0}  # view k's recording starts STARTS[k] frames into the scene


@pytest.fixture(scope="module")
def tracked(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """Frame folders whose views start at STARTS (CAM_2 6 frames late, CAM_3 4 early) and the
    views' 2D tracks in their own frame numbers: a 320x240 scene's ground truth plus 1 px noise,
    unseen and 15% of the other joints missing. The tracks method never reads the images, so the
    frames are one small image repeated (the frame counts are what matter)."""
    from mbw.synth import generate_scene

    scene = generate_scene(views=3, frames=150, size=(320, 240), seed=0)
    rng = np.random.default_rng(0)
    root = tmp_path_factory.mktemp("tracked") / "root"
    frame = root / "frame.png"
    root.mkdir()
    cv2.imwrite(str(frame), np.full((24, 32, 3), 90, np.uint8))
    n = scene.num_frames
    W = np.full((n, 3, scene.num_joints, 2), np.nan, np.float32)  # own frame numbers, padded
    for k, start in STARTS.items():
        d = root / "images" / f"CAM_{k}"
        d.mkdir(parents=True)
        for j in range(n - start):
            shutil.copyfile(frame, d / f"{j:04d}.png")
        w = scene.W[start:, k - 1] + rng.normal(0.0, 1.0, scene.W[start:, k - 1].shape)
        w[~scene.visible[start:, k - 1] | (rng.random(scene.visible[start:, k - 1].shape) < 0.15)] = np.nan
        W[: n - start, k - 1] = w
    frame.unlink()
    scene.skeleton.save(root / "skeleton.json")
    return root, W


def _write_tracks(out: Path, W: np.ndarray, manual_every: int = 0, likelihood: np.ndarray | None = None) -> Path:
    """An MBW-Zoo annot/ folder: W as W_Predictions (W_GT on every ``manual_every``-th frame),
    with a per-joint ``likelihood`` (N, V, P) as ``mbw import`` writes it."""
    from mbw.io.zoo import KEY_LIKELIHOOD, make_frames, save_zoo

    gt = np.full_like(W, np.nan)
    if manual_every:
        gt[::manual_every] = W[::manual_every]
    frames = make_frames(gt, W_pred=W)
    if likelihood is not None:
        for v, view in enumerate(frames):
            for i, f in enumerate(view):
                f[KEY_LIKELIHOOD] = likelihood[i, v].astype(np.float64)
    save_zoo(out, [f"CAM_{k + 1}" for k in range(W.shape[1])], frames)
    return out


def test_tracks_give_exact_offsets_on_frame_folders(tracked, tmp_path, capsys) -> None:
    root, W = tracked
    tracks = _write_tracks(tmp_path / "track-out" / "annot", W).parent  # as mbw track --output writes it
    assert main(["sync", str(root), "--tracks", str(tracks), "--out", str(tmp_path / "sync.json")]) == 0
    doc = json.loads((tmp_path / "sync.json").read_text())
    assert doc["offsets"] == {"CAM_2": 6, "CAM_3": -4}
    assert set(doc["method"].values()) == {"tracks"} and all(c > 0.1 for c in doc["confidence"].values())
    assert "| CAM_3 | -4 |" in capsys.readouterr().out


def test_tracks_of_a_static_animal_write_nothing(tracked, tmp_path, capsys) -> None:
    """Every frame of every view shows the same pose (the animal and the cameras still): every
    offset fits the tracks alike, so none is written, however confident its valley looks."""
    root, W = tracked
    still = np.where(np.isfinite(W), W[:1] + np.random.default_rng(2).normal(0, 1.0, W.shape), np.nan)
    tracks = _write_tracks(tmp_path / "still" / "annot", still.astype(np.float32)).parent
    out = tmp_path / "sync.json"
    assert main(["sync", str(root), "--tracks", str(tracks), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "cannot tell the offset of CAM_2 from tracks" in err and "the animal moves too little" in err
    assert "\n" not in err and not out.exists()


def test_tracks_from_the_labels_in_root_annot_are_used_automatically(tracked, tmp_path) -> None:
    """An imported DeepLabCut project: every frame has machine labels, a few have manual ones;
    5% of the machine labels jumped to the background, with a low likelihood (left out)."""
    root, W = tracked
    mine = tmp_path / "root"
    shutil.copytree(root, mine, symlinks=True)
    rng = np.random.default_rng(1)
    wrong = np.isfinite(W).all(-1) & (rng.random(W.shape[:3]) < 0.05)
    W = W.copy()
    W[wrong] = rng.uniform((0, 0), (320, 240), (int(wrong.sum()), 2))
    _write_tracks(mine / "annot", W, manual_every=25, likelihood=np.where(wrong, 0.1, 0.95))
    assert main(["sync", str(mine), "--out", str(tmp_path / "sync.json")]) == 0
    doc = json.loads((tmp_path / "sync.json").read_text())
    assert doc["offsets"] == {"CAM_2": 6, "CAM_3": -4} and set(doc["method"].values()) == {"tracks"}


def test_tracks_from_a_run_are_shifted_back_to_each_views_frames(tracked, tmp_path) -> None:
    """RUN/labels are in the run's aligned frames (sources.json: the offsets it used)."""
    root, W = tracked
    run = tmp_path / "run"
    offs = [0, 3, 0]  # the run skipped CAM_2's first 3 frames
    aligned = np.full_like(W, np.nan)
    for v, o in enumerate(offs):
        aligned[: len(W) - o, v] = W[o:, v]
    _write_tracks(run / "labels", aligned)
    used = {f"CAM_{v + 1}": o for v, o in enumerate(offs)}
    (run / "labels" / "sources.json").write_text(json.dumps({"offsets": used}))
    assert main(["sync", str(root), "--tracks", str(run), "--out", str(tmp_path / "sync.json")]) == 0
    assert json.loads((tmp_path / "sync.json").read_text())["offsets"] == {"CAM_2": 6, "CAM_3": -4}


def test_bad_tracks_are_one_line_naming_the_file(tracked, tmp_path, capsys) -> None:
    root, W = tracked
    out = tmp_path / "s.json"
    wrong = _write_tracks(tmp_path / "wrong" / "annot", W[:, :, :-1])  # one joint fewer than the skeleton
    assert main(["sync", str(root), "--tracks", str(wrong), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(wrong / "CAM_1.pkl") in err and "skeleton mismatch" in err and "\n" not in err
    sparse = np.full_like(W, np.nan)
    sparse[::30] = W[::30]  # manual labels only, on 5 frames of each view
    few = _write_tracks(tmp_path / "few" / "annot", sparse)
    assert main(["sync", str(root), "--tracks", str(few), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(few / "CAM_2.pkl") in err and "too few overlapping labeled frames" in err and "\n" not in err
    assert main(["sync", str(root), "--tracks", str(few), "--method", "audio", "--out", str(out)]) == 2
    assert "--tracks is for --method tracks" in capsys.readouterr().err
    assert not out.exists()
    # automatic: sparse labels in ROOT/annot are not enough, so image motion is used, and said; the
    # frames are one image repeated, so the motion cannot tell either: nothing is written
    mine = tmp_path / "root"
    shutil.copytree(root, mine, symlinks=True)
    _write_tracks(mine / "annot", sparse)
    assert main(["sync", str(mine), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert "not syncing from the labels" in captured.out
    assert "cannot tell the offset of CAM_2 from motion" in captured.err and "\n" not in captured.err.strip()
    assert not out.exists()


def test_flow_tracks_of_mbw_track_sync_views_of_different_lengths(tmp_path, capsys) -> None:
    """The whole route without audio: rendered frame folders whose views start at STARTS (so
    they differ in length), manual labels on 10% of each view's own frames, ``mbw track`` (LK
    flow, each view on its own) and ``mbw sync --tracks`` on its output."""
    from mbw.io.zoo import make_frames, save_zoo
    from mbw.synth import generate_scene

    scene = generate_scene(views=3, frames=150, size=(192, 144), seed=0, label_fraction=0.1)
    root, n = tmp_path / "root", scene.num_frames
    W = np.full((n, 3, scene.num_joints, 2), np.nan, np.float32)  # manual labels, own frame numbers
    for k, start in STARTS.items():
        d = root / "images" / f"CAM_{k}"
        d.mkdir(parents=True)
        for j in range(n - start):
            cv2.imwrite(str(d / f"{j:04d}.png"), cv2.cvtColor(scene.render(start + j, k - 1), cv2.COLOR_RGB2BGR))
        W[: n - start, k - 1] = scene.W_manual[start:, k - 1]
    save_zoo(root / "annot", scene.view_names, make_frames(W))
    scene.skeleton.save(root / "skeleton.json")
    assert main(["track", "--input", str(root), "--output", str(tmp_path / "tracked"), "--no-progress"]) == 0
    assert main(["sync", str(root), "--tracks", str(tmp_path / "tracked"), "--out", str(tmp_path / "s.json")]) == 0
    doc = json.loads((tmp_path / "s.json").read_text())
    assert abs(doc["offsets"]["CAM_2"] - 6) <= 1 and abs(doc["offsets"]["CAM_3"] + 4) <= 1  # exact when measured
    assert set(doc["method"].values()) == {"tracks"}
