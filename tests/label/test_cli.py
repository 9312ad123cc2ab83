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
    """Refused with advice the command can follow: --sync, which then opens the recording with
    the views aligned, and keeps each view's labels in its own frame numbers (as fit reads them)."""
    import numpy as np

    from mbw.cli.label import build_state
    from mbw.io.zoo import load_zoo
    from mbw.sync import SyncResult, align_labels, frame_indices, save_sync

    for i in (0, 1, 2):  # CAM_2 started 3 frames after CAM_1
        (root / "images" / "CAM_2" / f"{i:04d}.jpg").unlink()
    err = fails(capsys, str(root))
    assert "CAM_2" in err and "different frame counts (CAM_1: 40, CAM_2: 37)" in err
    assert f"--sync sync.json (mbw sync {root} --out sync.json writes it)" in err
    sync = root.parent / "sync.json"
    save_sync(SyncResult("CAM_1", {"CAM_2": 3}), sync)
    state = build_state(root, None, sync=sync)
    assert state.seq.num_frames == 37 and state.seq.source_index(0, 5) == 8 and state.seq.source_index(1, 5) == 5
    W, version = state.store.get(5)
    W = np.full_like(W, np.nan)
    W[:, 0] = [[30.0, 40.0], [70.0, 50.0]]
    state.store.put(5, W, version)
    zoo = load_zoo(root / "annot")  # each view's own frames: CAM_1's frame 8, CAM_2's frame 5
    assert zoo.num_frames == 40
    np.testing.assert_array_equal(zoo.W_gt[8, 0, 0], [30, 40])
    np.testing.assert_array_equal(zoo.W_gt[5, 1, 0], [70, 50])
    assert np.isfinite(zoo.W_gt).all(-1).any(-1).sum() == 2
    aligned, _ = align_labels(zoo.W_gt, frame_indices(SyncResult("CAM_1", {"CAM_2": 3}), ["CAM_1", "CAM_2"],
                                                      [40, 37]))  # as mbw fit --data.sync reads them
    np.testing.assert_array_equal(aligned[5], state.store.get(5)[0])
    assert build_state(root, None, sync=sync).store.labeled_frames() == [5]  # and a restart reads them back
    (sync).write_text("{}")
    assert "not a sync file" in fails(capsys, str(root), "--sync", str(sync))


def test_labels_outside_the_image_are_refused_alike_by_import_and_label(capsys, root, tmp_path) -> None:
    """One rule: manual labels beyond the image's margin are refused by `mbw import` (naming the
    file, frame, view and joint) and by `mbw label` alike; within it both accept them."""
    import numpy as np

    pytest.importorskip("ndx_pose")
    from mbw.cli.label import build_state
    from mbw.io.interchange import MultiViewKeypoints
    from mbw.io.nwb import write_nwb
    from mbw.io.zoo import make_frames, save_zoo
    from mbw.sequence import LABEL_MARGIN
    from mbw.skeleton import Skeleton

    skel = Skeleton.load(root / "skeleton.json")
    W = np.full((40, 2, skel.num_joints, 2), np.nan)
    W[[3, 9], :, :3] = [50.0, 60.0]
    manual = np.zeros((40, 2), bool)
    manual[[3, 9]] = True
    edge = 160 + 1 + LABEL_MARGIN * 160  # the last x inside the 160 px wide image's margin

    def both(x: float) -> tuple[int, str, str | None]:
        W[9, 1, 2] = [x, 60.0]
        kp = MultiViewKeypoints(["CAM_1", "CAM_2"], W, skel, manual=manual,
                                videos=[root / "images" / "CAM_1", root / "images" / "CAM_2"])
        nwb = write_nwb(kp, tmp_path / f"labels{x}.nwb")
        imported = main(["import", str(nwb), "--out", str(tmp_path / f"imported{x}")])
        import_err = capsys.readouterr().err.strip()
        save_zoo(root / "annot", ["CAM_1", "CAM_2"], make_frames(W))
        try:
            build_state(root, None)
            label_err = None
        except Exception as exc:  # noqa: BLE001
            label_err = str(exc)
        return imported, import_err, label_err

    code, import_err, label_err = both(edge + 0.5)
    problem = f"frame 9, view CAM_2, joint 2 ({skel.names[2]}): label ({edge + 0.5:.1f}, 60.0) lies outside the " \
              "160x120 image (1 such labels)"
    assert code == 2 and import_err.endswith(problem) and str(tmp_path / f"labels{edge + 0.5}.nwb") in import_err
    assert label_err is not None and label_err.endswith(problem) and "CAM_2.pkl" in label_err
    code, import_err, label_err = both(edge - 0.5)
    assert code == 0 and label_err is None
    build_state(tmp_path / f"imported{edge - 0.5}", None)  # and the label app opens what import wrote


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
