"""``mbw label`` (mbw/cli/label.py) on bad input: one line naming the file, exit code 2, before any server
starts. (Here rather than in tests/cli/ to share the recording fixtures of tests/label/conftest.py.)"""

from __future__ import annotations

import shutil
import socket

import pytest

from mbw.cli import main


def fails(capsys, *argv: str) -> str:
    assert main(["label", *argv, "--no-browser"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("mbw: error: ") and err.count("\n") == 1, err
    return err


def test_root_without_images(capsys, tmp_path) -> None:
    assert "images" in fails(capsys, str(tmp_path))
    assert "not found" in fails(capsys, str(tmp_path / "missing"))
    (tmp_path / "images").mkdir()
    assert "no CAM_<k>" in fails(capsys, str(tmp_path))


def test_views_with_different_frame_counts(capsys, root) -> None:
    (root / "images" / "CAM_2" / "0039.jpg").unlink()
    err = fails(capsys, str(root))
    assert "CAM_2" in err and "different frame counts" in err


def test_unreadable_image(capsys, root) -> None:
    img = root / "images" / "CAM_1" / "0017.jpg"
    img.write_bytes(img.read_bytes()[:300])  # truncated in the middle of the file
    assert str(img) in fails(capsys, str(root))
    img.write_bytes(b"")
    assert "empty" in fails(capsys, str(root))


def test_bad_annotations_and_run(capsys, root, tmp_path) -> None:
    (root / "annot").mkdir()
    (root / "annot" / "CAM_1.pkl").write_bytes(b"not a pickle")
    assert "views ['CAM_1']" in fails(capsys, str(root))  # CAM_2.pkl is missing
    (root / "annot" / "CAM_2.pkl").write_bytes(b"not a pickle")
    assert "CAM_1.pkl" in fails(capsys, str(root))
    shutil.rmtree(root / "annot")
    assert "run folder not found" in fails(capsys, str(root), "--run", str(tmp_path / "norun"))


def test_port_in_use(capsys, root) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        err = fails(capsys, str(root), "--port", str(port))
    assert f"port {port}" in err and "in use" in err


@pytest.mark.parametrize("arg", ["--fraction=0", "--port=70000"])
def test_bad_options(capsys, root, arg) -> None:
    fails(capsys, str(root), arg)


def test_run_with_a_detector_of_another_skeleton(capsys, scene, root, run_dir, detector_checkpoint) -> None:
    from mbw.skeleton import Skeleton

    detector_checkpoint(run_dir / "detector.ckpt", Skeleton.generic(scene[0].num_joints))
    err = fails(capsys, str(root), "--run", str(run_dir))
    assert "detector.ckpt" in err and "another skeleton" in err
