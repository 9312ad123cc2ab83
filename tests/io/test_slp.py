"""SLEAP .slp through sleap-io: round trip, one file per view, multi-animal and bad files refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("sleap_io")

import sleap_io as sio  # noqa: E402

from mbw.errors import InputError  # noqa: E402
from mbw.io.slp import read_sleap, to_sleap_labels, write_slp  # noqa: E402

from .conftest import assert_same_labels, frame_folders, make_keypoints, slp_package  # noqa: E402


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


def _two_frames(sk, video, scores=None):
    """A user instance on frame 3 and a predicted one (point scores ``scores``) on frame 5."""
    user = sio.Instance.from_numpy(np.array([[1.0, 2.0], [3.0, 4.0]]), skeleton=sk)
    pred = sio.PredictedInstance.from_numpy(np.array([[1.5, 2.5], [3.5, 4.5]]), skeleton=sk,
                                            point_scores=np.array(scores or [1.1, 0.3]), score=1.4)
    return [sio.LabeledFrame(video=video, frame_idx=3, instances=[user]),
            sio.LabeledFrame(video=video, frame_idx=5, instances=[pred])]


@pytest.mark.parametrize("stored", ["D:/data/session1/cam1.mp4", "D:\\data\\session1\\cam1.mp4",
                                    "/home/someone/cam1.mp4"])
def test_a_moved_video_is_found_beside_the_file(tmp_path: Path, stored: str) -> None:
    """As sleap-io finds it: the stored path of another machine, the video beside the .slp."""
    from mbw.io.video import write_video

    sk = sio.Skeleton(nodes=["a", "b"])
    video = sio.Video(filename=stored, open_backend=False)
    sio.save_slp(sio.Labels(labeled_frames=_two_frames(sk, video), videos=[video], skeletons=[sk]),
                 str(tmp_path / "labels.slp"))
    assert sio.load_slp(str(tmp_path / "labels.slp"), open_videos=False).videos[0].filename == stored.replace("\\", "/")
    back = read_sleap([tmp_path / "labels.slp"])
    assert back.videos == [None] and back.stored_videos == [stored.replace("\\", "/")]
    beside = write_video(tmp_path / "cam1.mp4", [np.zeros((16, 16, 3), np.uint8)] * 8)
    back = read_sleap([tmp_path / "labels.slp"])
    assert back.videos == [beside] and back.view_names == ["cam1"] and back.num_frames == 8


def test_predicted_instances_are_candidates_and_scores_above_1_map_to_likelihood_1(tmp_path: Path) -> None:
    """SLEAP's point scores (confidence-map peaks, 1.1 in real files) are kept as scores; the
    likelihood is the score clipped to [0, 1]; a predicted instance is never a manual label."""
    from mbw.io.interchange import write_zoo_root
    from mbw.io.video import write_video
    from mbw.io.zoo import KEY_LIKELIHOOD, KEY_SOURCE_SCORE, read_view

    write_video(tmp_path / "cam1.mp4", [np.zeros((16, 16, 3), np.uint8)] * 8)
    sk = sio.Skeleton(nodes=["a", "b"])
    video = sio.Video(filename=str(tmp_path / "cam1.mp4"), open_backend=False)
    frames = _two_frames(sk, video)
    both = sio.PredictedInstance.from_numpy(np.array([[9.0, 9.0], [9.0, 9.0]]), skeleton=sk,
                                            point_scores=np.array([0.9, 0.9]), score=1.8)
    frames[0].instances.append(both)  # a frame with a user and a predicted instance: the user's
    sio.save_slp(sio.Labels(labeled_frames=frames, videos=[video], skeletons=[sk]), str(tmp_path / "p.slp"))
    back = read_sleap([tmp_path / "p.slp"])
    assert back.manual[:, 0].tolist() == [i == 3 for i in range(8)]
    np.testing.assert_array_equal(back.W[3, 0], [[1, 2], [3, 4]])
    np.testing.assert_allclose(back.likelihood[5, 0], [1.0, 0.3])
    np.testing.assert_allclose(back.score[5, 0], [1.1, 0.3])
    root = write_zoo_root(back, tmp_path / "root")
    f5 = read_view(root / "annot" / "CAM_1.pkl")[5]
    np.testing.assert_allclose(f5[KEY_SOURCE_SCORE], [1.1, 0.3], rtol=1e-6)
    np.testing.assert_allclose(f5[KEY_LIKELIHOOD], [1.0, 0.3], rtol=1e-6)
    # mbw sync --pcutoff 0.6 reads the likelihood: the joint scored 1.1 stays, the one at 0.3 goes
    from mbw.sync_recording import load_tracks

    W = load_tracks(root / "annot", root, 0.6).W
    assert np.isfinite(W[5, 0, 0]).all() and np.isnan(W[5, 0, 1]).all()


def test_pkg_slp_with_embedded_images_imports(tmp_path: Path) -> None:
    from mbw.io.frames import ImageFolderSource
    from mbw.io.interchange import write_zoo_root

    pkg, paths, images = slp_package(tmp_path)
    with_video = read_sleap([pkg])  # the original videos are at hand: they are used, frame numbers kept
    assert with_video.videos == paths and with_video.manual[:, 0].tolist() == [i in (3, 7) for i in range(10)]
    for p in paths:
        p.rename(p.with_suffix(".moved"))
    back = read_sleap([pkg])
    assert back.videos == [None, None] and back.view_names == ["cam1", "cam2"]
    assert back.num_frames == 2 and back.manual.all()  # sample i is the i-th embedded frame
    np.testing.assert_array_equal(back.W[1, 1], [[8, 3], [3, 4]])
    root = write_zoo_root(back, tmp_path / "root")
    src = ImageFolderSource(root / "images" / "CAM_2")
    assert [f.name for f in src.files] == ["img000003.png", "img000007.png"]
    assert np.abs(src[1].astype(int) - images[1][7]).max() <= 3  # the embedded (lossless) image of frame 7


def test_pkg_slp_views_must_embed_the_same_frames(tmp_path: Path) -> None:
    pkg, paths, _ = slp_package(tmp_path, frames=((3, 7), (3,)))
    for p in paths:
        p.unlink()
    with pytest.raises(InputError, match=r"train.pkg.slp: frame 7 is embedded in one view but not in another"):
        read_sleap([pkg])
    given = frame_folders(tmp_path / "given", ["a", "b"], n=8)
    back = read_sleap([pkg], videos=given)  # --videos: the labels stay on their frame numbers
    assert back.videos == given and back.manual[:, 0].tolist() == [i in (3, 7) for i in range(8)]
