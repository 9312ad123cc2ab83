"""``mbw sync`` on synthetic scenes with known offsets: H.264 videos sharing a clap on their audio
tracks (offsets exact), frame folders without audio where one view starts late (motion energy,
within one frame), and the DataModule taking the result as ``--data.sync``."""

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


def test_bad_sync_inputs_are_one_line(scene, tmp_path, capsys) -> None:
    assert main(["sync", str(scene), "--method", "audio", "--out", str(tmp_path / "s.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "CAM_1: no audio track" in err and "\n" not in err
    one = tmp_path / "one" / "images"
    shutil.copytree(scene / "images" / "CAM_1", one / "CAM_1")
    assert main(["sync", str(tmp_path / "one"), "--out", str(tmp_path / "s.json")]) == 2
    assert "needs at least two views" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()
