"""``mbw predict``: a checkpoint on a tiny video and a frame folder writes every output; bad
checkpoints and bad arguments fail with one clear line."""

import json

import cv2
import numpy as np
import pytest
import torch

from mbw.cli import main
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.io.dlc import read_dlc_csv
from mbw.io.zoo import load_zoo, read_view
from mbw.models.detector import KeypointDetector
from mbw.skeleton import Skeleton

SKELETON = Skeleton(names=("head", "left", "right"), bones=((0, 1), (0, 2)), pairs=((1, 2),))


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(0)
    model = KeypointDetector.from_skeleton(SKELETON, backbone="hrnet_tiny_w8", codec=HeatmapCodec(32, 8))
    path = tmp_path_factory.mktemp("ckpt") / "detector.ckpt"
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}, path)
    return path


def frames(n=4, size=(48, 40)):
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (size[1], size[0], 3)).astype(np.uint8) for _ in range(n)]


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("in") / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (48, 40))
    for f in frames(5):
        writer.write(f[..., ::-1])
    writer.release()
    return path


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("in") / "cam"
    path.mkdir()
    for i, f in enumerate(frames(3, (40, 30))):
        cv2.imwrite(str(path / f"img{i}.png"), f[..., ::-1])
    return path


def test_video_writes_csv_zoo_and_labeled_video(tmp_path, ckpt, video, capsys):
    out = tmp_path / "out"
    before = video.read_bytes()
    rc = main(
        [
            "predict",
            "--ckpt",
            str(ckpt),
            "--video",
            str(video),
            str(video),
            "--output",
            str(out),
            "--labeled-video",
            "--no-progress",
        ]
    )
    assert rc == 0
    assert "video CAM_" not in capsys.readouterr().err  # --no-progress: no bar for the labeled videos either
    for k in (1, 2):
        W, like, parts, index = read_dlc_csv(out / f"CAM_{k}.csv")
        assert W.shape == (5, 3, 2) and np.isfinite(W).all() and parts == list(SKELETON.names)
        assert ((like >= 0) & (like <= 1)).all()
        view = read_view(out / "annot" / f"CAM_{k}.pkl")
        assert len(view) == 5 and np.allclose(view[0]["W_Predictions"], W[0], atol=1e-3)
        assert np.allclose(view[0]["BBox"], [0, 0, 47, 39]) and isinstance(view[0]["confidence"], bool)
        assert view[0]["joint_peak"].shape == (3,) and np.isnan(view[0]["W_GT"]).all()
        cap = cv2.VideoCapture(str(out / f"CAM_{k}_labeled.mp4"))
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
        cap.release()
    assert load_zoo(out / "annot").W_pred.shape == (5, 2, 3, 2)
    assert json.loads((out / "views.json").read_text())["views"]["CAM_1"] == str(video)
    assert video.read_bytes() == before  # input untouched


def test_frames_folder_with_box(tmp_path, ckpt, folder):
    out = tmp_path / "out"
    rc = main(
        [
            "predict",
            "--ckpt",
            str(ckpt),
            "--frames",
            str(folder),
            "--output",
            str(out),
            "--box",
            "5,4,30,25",
            "--no-progress",
        ]
    )
    assert rc == 0
    W, _, _, index = read_dlc_csv(out / "CAM_1.csv")
    assert W.shape == (3, 3, 2) and index == ["img0.png", "img1.png", "img2.png"]
    assert np.allclose(read_view(out / "annot" / "CAM_1.pkl")[0]["BBox"], [5, 4, 30, 25])
    assert not (out / "CAM_1_labeled.mp4").exists()


def test_missing_checkpoint(tmp_path, video, capsys):
    rc = main(
        [
            "predict",
            "--ckpt",
            str(tmp_path / "none.ckpt"),
            "--video",
            str(video),
            "--output",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "none.ckpt: checkpoint not found" in err and err.count("\n") == 1


def test_checkpoint_of_another_skeleton(tmp_path, ckpt, video, capsys):
    other = tmp_path / "skeleton.json"
    Skeleton(names=("a", "b", "c")).save(other)
    rc = main(
        [
            "predict",
            "--ckpt",
            str(ckpt),
            "--video",
            str(video),
            "--output",
            str(tmp_path / "o"),
            "--skeleton",
            str(other),
        ]
    )
    assert rc == 2 and "another skeleton" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_not_a_checkpoint(tmp_path, video, capsys):
    bad = tmp_path / "bad.ckpt"
    torch.save({"weights": torch.zeros(3)}, bad)
    rc = main(["predict", "--ckpt", str(bad), "--video", str(video), "--output", str(tmp_path / "o")])
    assert rc == 2 and "not an mbw detector checkpoint" in capsys.readouterr().err


@pytest.mark.parametrize("box", ["1,2,3", "5,5,1,9", "a,b,c,d"])
def test_bad_box(tmp_path, ckpt, video, box, capsys):
    rc = main(["predict", "--ckpt", str(ckpt), "--video", str(video), "--output", str(tmp_path / "o"), "--box", box])
    assert rc == 2 and "--box must be" in capsys.readouterr().err


def test_output_inside_input_and_wrong_kind(tmp_path, ckpt, folder, video, capsys):
    rc = main(["predict", "--ckpt", str(ckpt), "--frames", str(folder), "--output", str(folder / "out")])
    assert rc == 2 and "must not be inside the input folder" in capsys.readouterr().err
    rc = main(["predict", "--ckpt", str(ckpt), "--video", str(folder), "--output", str(tmp_path / "o")])
    assert rc == 2 and "--video expects video files" in capsys.readouterr().err
    rc = main(["predict", "--ckpt", str(ckpt), "--frames", str(video), "--output", str(tmp_path / "o")])
    assert rc == 2 and "--frames expects folders" in capsys.readouterr().err
    rc = main(
        [
            "predict",
            "--ckpt",
            str(ckpt),
            "--video",
            str(tmp_path / "nope.mp4"),
            "--output",
            str(tmp_path / "o"),
        ]
    )
    assert rc == 2 and "nope.mp4" in capsys.readouterr().err
