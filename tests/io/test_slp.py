"""SLEAP .slp through sleap-io: round trip, one file per view, multi-animal and bad files refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sleap_io")

import sleap_io as sio  # noqa: E402

from mbw.errors import InputError  # noqa: E402
from mbw.io.slp import read_sleap, to_sleap_labels, write_slp  # noqa: E402

from .conftest import assert_same_labels, frame_folders, make_keypoints  # noqa: E402


def test_round_trip_keeps_labels_likelihood_manual_flags_and_skeleton(tmp_path: Path) -> None:
    kp = make_keypoints(frame_folders(tmp_path, ["top", "side"]))
    write_slp(kp, tmp_path / "out.slp")
    back = read_sleap([tmp_path / "out.slp"])
    assert_same_labels(kp, back)
    assert back.view_names == ["top", "side"] and back.videos == kp.videos
    assert back.skeleton == kp.skeleton  # bones and left/right pairs too


def test_one_file_per_view_and_skeleton_mismatch(tmp_path: Path) -> None:
    kp = make_keypoints()
    labels = to_sleap_labels(kp)
    for k, name in enumerate(["top", "side"]):
        one = sio.Labels(labeled_frames=[lf for lf in labels.labeled_frames if lf.video is labels.videos[k]],
                         videos=[labels.videos[k]], skeletons=labels.skeletons)
        sio.save_slp(one, str(tmp_path / f"{name}.slp"))
    back = read_sleap([tmp_path / "top.slp", tmp_path / "side.slp"])
    assert back.view_names == ["top", "side"]
    assert_same_labels(kp, back)
    other = sio.Labels(labeled_frames=[], videos=[sio.Video(filename="x.mp4", open_backend=False)],
                       skeletons=[sio.Skeleton(nodes=["a", "b"])])
    sio.save_slp(other, str(tmp_path / "other.slp"))
    with pytest.raises(InputError, match=r"other.slp: skeleton mismatch between views"):
        read_sleap([tmp_path / "top.slp", tmp_path / "other.slp"])


def test_two_animals_in_a_frame_are_refused(tmp_path: Path) -> None:
    sk = sio.Skeleton(nodes=["a", "b"])
    video = sio.Video(filename="cam.mp4", open_backend=False)
    inst = [sio.Instance.from_numpy(np.array([[1.0, 2.0], [3.0, 4.0]]), skeleton=sk) for _ in range(2)]
    sio.save_slp(sio.Labels(labeled_frames=[sio.LabeledFrame(video=video, frame_idx=3, instances=inst)],
                            videos=[video], skeletons=[sk]), str(tmp_path / "two.slp"))
    with pytest.raises(InputError, match=r"two.slp: frame 3 of cam.mp4 has 2 instances: multi-animal"):
        read_sleap([tmp_path / "two.slp"])


@pytest.mark.parametrize("damage", ["truncate", "garbage", "missing"])
def test_bad_files_are_one_line_input_errors(tmp_path: Path, damage: str) -> None:
    path = tmp_path / "bad.slp"
    write_slp(make_keypoints(), tmp_path / "good.slp")
    data = (tmp_path / "good.slp").read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_text("not an hdf5 file")
    with pytest.raises(InputError) as e:
        read_sleap([path])
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_nwb_training_annotations_import_through_sleap_io(tmp_path: Path) -> None:
    """An NWB file of manual labels (ndx-pose training frames, as sleap-io writes them) reads as
    the same manual labels."""
    from mbw.io.video import write_video

    videos = [write_video(tmp_path / f"v{k}.mp4", [np.full((64, 64, 3), 20 * i, np.uint8) for i in range(12)])
              for k in range(2)]
    kp = make_keypoints(videos)
    kp.W[~kp.manual] = np.nan  # a training file holds the manual labels only
    labels = to_sleap_labels(kp)
    for v in labels.videos:
        v.open_backend = True
        v.open()
    sio.save_nwb(labels, str(tmp_path / "train.nwb"), "annotations")
    back = read_sleap([tmp_path / "train.nwb"], kind="nwb")
    np.testing.assert_array_equal(back.manual[:12], kp.manual)
    np.testing.assert_array_equal(back.W[:12][kp.manual], kp.W[kp.manual])


def test_written_file_follows_the_umask_and_leaves_no_temporaries(tmp_path: Path) -> None:
    import os

    old = os.umask(0o022)
    try:
        path = write_slp(make_keypoints(), tmp_path / "out.slp")
    finally:
        os.umask(old)
    assert oct(path.stat().st_mode & 0o777) == oct(0o644)
    assert [p.name for p in tmp_path.iterdir()] == ["out.slp"]
