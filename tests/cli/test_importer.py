"""``mbw import`` of other tools' files as their users have them: a DeepLabCut project holding
network outputs alone goes through import -> lift (predictions as candidates, the trusted
samples from their likelihood); a SLEAP file whose stored video path is foreign, and the
refusal that names --videos."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import yaml

from mbw.cli import main
from mbw.io.video import write_video
from mbw.io.zoo import KEY_LIKELIHOOD, KEY_S_PRED, load_zoo, read_view

_spec = importlib.util.spec_from_file_location("_test_lift", Path(__file__).with_name("test_lift.py"))
_lift = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_lift)
_io = importlib.util.spec_from_file_location("_io_conftest", Path(__file__).parents[1] / "io" / "conftest.py")
_conf = importlib.util.module_from_spec(_io)
_io.loader.exec_module(_conf)


def _predictions_project(tmp_path: Path, frames: int = 40) -> tuple[Path, np.ndarray, np.ndarray]:
    """A DeepLabCut project after ``analyze_videos`` and no labeling: config.yaml, two videos and
    their ``<video>DLC_<network>.h5``; the 2D of a moving shape seen by two cameras, likelihoods
    high (0.97-1) except on a few samples, one of them with a joint far off."""
    W = _lift._scene(frames=frames, views=2, joints=6)
    rng = np.random.default_rng(3)
    lik = rng.uniform(0.97, 1.0, W.shape[:3]).astype(np.float32)
    low = [(4, 0), (11, 1), (25, 0)]
    for i, v in low:
        lik[i, v] = rng.uniform(0.05, 0.4, W.shape[2])
    W[25, 0, 2] += 60.0  # the network put a joint in the wrong place here (and was unsure)
    proj = tmp_path / "walk-me-2025-01-01"
    names = [f"j{k}" for k in range(W.shape[2])]
    videos = []
    (proj / "videos").mkdir(parents=True)
    for v, cam in enumerate(["cam1", "cam2"]):
        videos.append(write_video(proj / "videos" / f"{cam}.mp4",
                                  [np.full((64, 96, 3), 8 * i % 255, np.uint8) for i in range(frames)], fps=30))
        _conf.dlc_network_output(proj / "videos" / f"{cam}DLC_resnet50_walkJan1shuffle1_1000.h5", W[:, v], lik[:, v],
                                 names)
    (proj / "labeled-data").mkdir()
    (proj / "config.yaml").write_text(yaml.safe_dump(
        {"Task": "walk", "scorer": "me", "date": "Jan1", "bodyparts": names, "multianimalproject": False,
         "video_sets": {str(p): {"crop": "0, 96, 0, 64"} for p in videos}}))
    return proj, W, lik


def test_network_outputs_alone_import_and_lift(tmp_path: Path, capsys, tree_hash) -> None:
    pytest.importorskip("tables")
    proj, W, lik = _predictions_project(tmp_path)
    before = tree_hash(proj)
    root = tmp_path / "root"
    assert main(["import", str(proj), "--out", str(root)]) == 0
    out = capsys.readouterr()
    assert "0 manual samples and 80 predicted samples" in out.out and "mbw lift --input" in out.out
    zoo = load_zoo(root / "annot")
    assert not zoo.manual.any()  # predictions are candidates, never manual labels
    np.testing.assert_allclose(zoo.W_pred, W, rtol=1e-6)
    np.testing.assert_allclose(zoo.frames[0][4][KEY_LIKELIHOOD], lik[4, 0], rtol=1e-6)
    lifted = tmp_path / "lifted"
    assert main(["lift", "--input", str(root / "annot"), "--output", str(lifted), *_lift.STEPS]) == 0
    err = capsys.readouterr().err
    assert "no manual labels" in err and "trusting the 77 of 80 samples whose every joint has likelihood >= 0.95" in err
    frames = read_view(lifted / "CAM_1.pkl")
    assert len(frames) == 40 and all(np.isfinite(f[KEY_S_PRED]).all() for f in frames)
    assert frames[0]["confidence"] and not frames[25]["confidence"]  # the displaced sample is flagged
    assert tree_hash(proj) == before


def test_predictions_too_unsure_to_trust_are_one_line(tmp_path: Path, capsys) -> None:
    pytest.importorskip("tables")
    proj, _, _ = _predictions_project(tmp_path)
    root = tmp_path / "root"
    assert main(["import", str(proj), "--out", str(root)]) == 0
    capsys.readouterr()
    assert main(["lift", "--input", str(root / "annot"), "--output", str(tmp_path / "o"),
                 "--trust-likelihood", "0.999"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "trusted frame(s)" in err and "lower --trust-likelihood" in err, err
    assert not (tmp_path / "o").exists()


def test_sleap_video_not_found_names_the_stored_path_and_videos(tmp_path: Path, capsys) -> None:
    sio = pytest.importorskip("sleap_io")
    sk = sio.Skeleton(nodes=["a", "b"])
    video = sio.Video(filename="D:/data/session1/cam1.mp4", open_backend=False)
    inst = sio.Instance.from_numpy(np.array([[1.0, 2.0], [3.0, 4.0]]), skeleton=sk)
    sio.save_slp(sio.Labels(labeled_frames=[sio.LabeledFrame(video=video, frame_idx=3, instances=[inst])],
                            videos=[video], skeletons=[sk]), str(tmp_path / "labels.slp"))
    out = tmp_path / "root"
    assert main(["import", str(tmp_path / "labels.slp"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "labels.slp: view cam1: no video or frame folder found (the labels name " \
        "D:/data/session1/cam1.mp4: not there, nor beside the labels); give --videos" in err, err
    assert not out.exists()
    write_video(tmp_path / "cam1.mp4", [np.zeros((16, 16, 3), np.uint8)] * 6)  # beside the file: found
    assert main(["import", str(tmp_path / "labels.slp"), "--out", str(out)]) == 0
    assert (out / "images" / "CAM_1.mp4").resolve() == (tmp_path / "cam1.mp4").resolve()


def test_pkg_slp_imports_its_embedded_images(tmp_path: Path, capsys) -> None:
    pytest.importorskip("sleap_io")
    from mbw.io.frames import ImageFolderSource

    pkg, paths, _ = _conf.slp_package(tmp_path)
    for p in paths:
        p.unlink()
    assert main(["import", str(pkg), "--out", str(tmp_path / "root")]) == 0
    assert "4 manual samples" in capsys.readouterr().out
    assert len(ImageFolderSource(tmp_path / "root" / "images" / "CAM_1")) == 2
    assert load_zoo(tmp_path / "root" / "annot").manual.all()

