"""NWB pose files (pynwb + ndx-pose): the layouts tools write (ndx-pose 0.1.1, 0.3.0 and the
current version, one and two cameras, with and without training labels, DLC2NWB, sleap-io),
mbw's own round trip, bad files.

The fixtures are written by the installed pynwb/ndx-pose; the older layouts are then made with
h5py exactly as those versions store them: 0.1.1 keeps ``nodes`` and ``edges`` on the
``PoseEstimation`` group (no Skeleton, no camera), 0.3.0 links each camera ``Device`` by its own
name (there was no ``device`` link), DLC2NWB writes the 0.1 layout with one ``PoseEstimation``
per file and series named ``<individual>_<bodypart>``.
"""

from __future__ import annotations

import datetime
import warnings
from pathlib import Path

import numpy as np
import pytest

ndx_pose = pytest.importorskip("ndx_pose")
pynwb = pytest.importorskip("pynwb")
h5py = pytest.importorskip("h5py")

from mbw.errors import InputError  # noqa: E402
from mbw.io.nwb import read_nwb, write_nwb  # noqa: E402

from .conftest import assert_same_labels, frame_folders, make_keypoints  # noqa: E402

JOINTS = ["snout", "left_ear", "right_ear"]
N = 12


def _views(n_views: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    W = rng.uniform(0, 60, (N, n_views, len(JOINTS), 2))
    W[4, 0, 1] = np.nan
    return W, rng.uniform(0, 1, (N, n_views, len(JOINTS)))


def pose_file(path: Path, W: np.ndarray, conf: np.ndarray, cameras: list[str | None], videos: list[Path],
              labels: dict[tuple[int, int], np.ndarray] | None = None, multicamera: bool = False,
              pe_names: list[str] | None = None, series_prefix: str = "", scorer: str = "DLC_resnet50_mouse") -> Path:
    """An NWB file as the installed ndx-pose writes it: one PoseEstimation per camera (inside a
    MultiCameraPoseEstimation with ``multicamera``), linked to its camera Device and to its video
    by ``original_videos`` (or, with ``labels``, by an ImageSeries in PoseTraining, whose training
    frames hold ``labels[(frame, view)]``)."""
    nwb = pynwb.NWBFile(session_description="s", identifier="i",
                        session_start_time=datetime.datetime(2024, 1, 1, tzinfo=datetime.UTC))
    behavior = nwb.create_processing_module(name="behavior", description="processed behavioral data")
    nodes = [series_prefix + j for j in JOINTS]
    skel = ndx_pose.Skeleton(name="subject", nodes=nodes, edges=np.array([[0, 1], [0, 2]], np.uint8))
    behavior.add(ndx_pose.Skeletons(skeletons=[skel]))
    sources, pes = [], []
    for k, cam in enumerate(cameras):
        device = nwb.create_device(name=cam) if cam else None
        source = None
        if labels is not None:
            from pynwb.image import ImageSeries

            source = ImageSeries(name=f"video{k}", external_file=[str(videos[k])], format="external",
                                 starting_frame=[0], rate=30.0, num_samples=N, device=device)
            sources.append(source)
        series = [ndx_pose.PoseEstimationSeries(
            name=node, description="d", data=W[:, k, j], unit="pixels", reference_frame="top left",
            rate=30.0, confidence=conf[:, k, j], confidence_definition="Softmax output of the deep neural network.")
            for j, node in enumerate(nodes)]
        kwargs = {"source_video": source} if source is not None else {"original_videos": [str(videos[k])]}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            pes.append(ndx_pose.PoseEstimation(
                name=(pe_names or [f"pose_{cam}" for cam in cameras])[k], pose_estimation_series=series,
                description="2D keypoints", scorer=scorer, source_software="DeepLabCut", skeleton=skel,
                device=device, **kwargs))
    if multicamera:
        behavior.add(ndx_pose.MultiCameraPoseEstimation(name="multi", pose_estimations=pes, skeleton=skel))
    else:
        for pe in pes:
            behavior.add(pe)
    if labels is not None:
        frames = []
        for (i, k), xy in labels.items():
            inst = ndx_pose.SkeletonInstance(name="instance", node_locations=xy, node_visibility=np.isfinite(xy).all(1),
                                             skeleton=skel)
            frames.append(ndx_pose.TrainingFrame(
                name=f"frame_{k}_{i}", annotator="me", source_video=sources[k], source_video_frame_index=np.uint64(i),
                skeleton_instances=ndx_pose.SkeletonInstances(skeleton_instances=[inst])))
        behavior.add(ndx_pose.PoseTraining(training_frames=ndx_pose.TrainingFrames(training_frames=frames),
                                           source_videos=ndx_pose.SourceVideos(image_series=sources)))
    with pynwb.NWBHDF5IO(str(path), "w") as io:
        io.write(nwb)
    return path


def _cached_spec_version(f, version: str) -> None:
    (old,) = f["specifications/ndx-pose"].keys()
    f.move(f"specifications/ndx-pose/{old}", f"specifications/ndx-pose/{version}")


def to_0_1_1(path: Path) -> Path:
    """The ndx-pose 0.1.1 layout: ``nodes``/``edges`` datasets on each PoseEstimation, no Skeleton,
    no camera link."""
    with h5py.File(path, "r+") as f:
        for name in list(f["processing/behavior"]):
            g = f[f"processing/behavior/{name}"]
            if g.attrs["neurodata_type"] != "PoseEstimation":
                continue
            (link,) = [k for k in g if g[k].attrs.get("neurodata_type") == "Skeleton"]  # named after its target
            nodes, edges = g[f"{link}/nodes"][:], g[f"{link}/edges"][:]
            del g[link]
            if "device" in g:
                del g["device"]
            g.create_dataset("nodes", data=nodes, dtype=h5py.string_dtype())
            g.create_dataset("edges", data=edges.astype(np.uint8))
        del f["processing/behavior/Skeletons"]
        _cached_spec_version(f, "0.1.1")
    return path


def to_0_3_0(path: Path, extra_camera: str | None = None) -> Path:
    """The ndx-pose 0.3.0 layout: each camera linked under its own name (``devices``), optionally a
    second camera linked from the same PoseEstimation."""
    with h5py.File(path, "r+") as f:
        for name in list(f["processing/behavior"]):
            g = f[f"processing/behavior/{name}"]
            if g.attrs["neurodata_type"] != "PoseEstimation":
                continue
            target = g.get("device", getlink=True).path
            del g["device"]
            g[target.rsplit("/", 1)[1]] = h5py.SoftLink(target)
            if extra_camera:
                f.create_group(f"general/devices/{extra_camera}")
                for key, value in f[target].attrs.items():
                    f[f"general/devices/{extra_camera}"].attrs[key] = value
                g[extra_camera] = h5py.SoftLink(f"/general/devices/{extra_camera}")
        _cached_spec_version(f, "0.3.0")
    return path


def _sleap_io_nwb(path: Path, nwb_format: str, change) -> tuple:
    """An NWB file as sleap-io writes it (``nwb_format``) from :func:`make_keypoints` over two
    12-frame videos beside it, after ``change(kp)``; returns (kp, videos)."""
    sio = pytest.importorskip("sleap_io")
    from mbw.io.slp import to_sleap_labels
    from mbw.io.video import write_video

    videos = [write_video(path.parent / f"v{k}.mp4", [np.full((64, 64, 3), 20 * i, np.uint8) for i in range(12)])
              for k in range(2)]
    kp = make_keypoints(videos)
    change(kp)
    labels = to_sleap_labels(kp)
    for v in labels.videos:
        v.open_backend = True
        v.open()
    sio.save_nwb(labels, str(path), nwb_format)
    return kp, videos


def test_current_layout_one_camera_predictions(tmp_path: Path) -> None:
    W, conf = _views(1)
    (video,) = frame_folders(tmp_path, ["cam"], n=N)
    kp = read_nwb(pose_file(tmp_path / "one.nwb", W, conf, ["camera1"], [video]))
    assert kp.view_names == ["camera1"] and list(kp.skeleton.names) == JOINTS
    assert kp.skeleton.bones == ((0, 1), (0, 2))
    assert not kp.manual.any()  # predictions: candidates, not labels
    np.testing.assert_array_equal(kp.W, W.astype(np.float32))
    present = np.isfinite(W).all(-1)
    np.testing.assert_allclose(kp.likelihood[present], conf[present].astype(np.float32))
    assert np.isnan(kp.likelihood[~present]).all()
    assert kp.videos == [video]


@pytest.mark.parametrize("multicamera", [False, True])
def test_current_layout_two_cameras_with_training_labels(tmp_path: Path, multicamera: bool) -> None:
    W, conf = _views(2)
    videos = frame_folders(tmp_path, ["a", "b"], n=N)
    truth = {(2, 0): W[2, 0] + 1.5, (2, 1): W[2, 1] - 2.0, (9, 1): W[9, 1] + 0.25}
    truth[(9, 1)][2] = np.nan  # a joint not labeled
    kp = read_nwb(pose_file(tmp_path / "two.nwb", W, conf, ["camera1", "camera2"], videos, labels=truth,
                            multicamera=multicamera))
    assert kp.view_names == ["camera1", "camera2"]
    assert kp.videos == videos
    expect_manual = np.zeros((N, 2), bool)
    for (i, k), xy in truth.items():
        expect_manual[i, k] = True
        np.testing.assert_array_equal(kp.W[i, k], xy.astype(np.float32))
        assert (kp.likelihood[i, k][np.isfinite(xy).all(1)] == 1).all()
    np.testing.assert_array_equal(kp.manual, expect_manual)
    rest = ~expect_manual
    np.testing.assert_array_equal(kp.W[rest], W.astype(np.float32)[rest])


def test_training_labels_alone_are_views_of_their_videos(tmp_path: Path) -> None:
    """A file of training frames without predictions (as sleap-io writes annotations)."""
    def labels_only(kp) -> None:
        kp.W[~kp.manual] = np.nan

    kp, videos = _sleap_io_nwb(tmp_path / "train.nwb", "annotations", labels_only)
    back = read_nwb(tmp_path / "train.nwb")
    assert back.num_views == 2 and [v.resolve() for v in back.videos] == [v.resolve() for v in videos]
    m = back.num_frames  # up to the last labeled frame
    np.testing.assert_array_equal(back.manual, kp.manual[:m])
    assert not kp.manual[m:].any()
    np.testing.assert_array_equal(back.W[back.manual], kp.W[:m][kp.manual[:m]])


def test_ndx_pose_0_1_1_layout(tmp_path: Path) -> None:
    W, conf = _views(2)
    videos = frame_folders(tmp_path, ["left", "right"], n=N)
    path = to_0_1_1(pose_file(tmp_path / "old.nwb", W, conf, ["c1", "c2"], videos, pe_names=["left", "right"]))
    with h5py.File(path, "r") as f:  # the layout is the old one
        assert "nodes" in f["processing/behavior/left"] and "skeleton" not in f["processing/behavior/left"]
        assert list(f["specifications/ndx-pose"]) == ["0.1.1"]
    kp = read_nwb(path)
    assert kp.view_names == ["left", "right"]  # no cameras: the PoseEstimations' names
    assert list(kp.skeleton.names) == JOINTS and kp.skeleton.bones == ((0, 1), (0, 2))
    np.testing.assert_array_equal(kp.W, W.astype(np.float32))
    assert not kp.manual.any()


def test_ndx_pose_0_3_0_layout_one_camera(tmp_path: Path) -> None:
    W, conf = _views(1)
    (video,) = frame_folders(tmp_path, ["v"], n=N)
    path = to_0_3_0(pose_file(tmp_path / "old.nwb", W, conf, ["camera1"], [video], pe_names=["PoseEstimation"]))
    with h5py.File(path, "r") as f:
        assert "camera1" in f["processing/behavior/PoseEstimation"]
    kp = read_nwb(path)
    assert kp.view_names == ["camera1"]
    np.testing.assert_array_equal(kp.W, W.astype(np.float32))


def test_ndx_pose_0_3_0_one_pose_estimation_linking_two_cameras_is_refused(tmp_path: Path) -> None:
    W, conf = _views(1)
    path = to_0_3_0(pose_file(tmp_path / "old.nwb", W, conf, ["camera1"], [tmp_path / "v.mp4"],
                              pe_names=["PoseEstimation"]), extra_camera="camera2")
    with pytest.raises(InputError) as e:
        read_nwb(path)
    msg = str(e.value)
    assert str(path) in msg and "links 2 cameras" in msg and "one PoseEstimation per camera" in msg
    assert "\n" not in msg


def test_dlc2nwb_files_one_per_camera(tmp_path: Path) -> None:
    """DLC2NWB: one file per analysed video, one PoseEstimation (ndx-pose 0.1 layout) with series
    ``ind1_<bodypart>``, the video in ``original_videos`` as the analysing machine saw it."""
    W, conf = _views(2)
    videos = frame_folders(tmp_path, ["m3v1", "m3v2"], n=N)
    files = []
    for k, video in enumerate(videos):
        stored = Path("D:/experiments/videos") / video.name  # another computer's path; the video is beside the file
        f = pose_file(tmp_path / f"{video.name}DLC_resnet50_openfieldAug20shuffle1_30000_ind1.nwb", W[:, [k]],
                      conf[:, [k]], [None], [stored], pe_names=["PoseEstimation"], series_prefix="ind1_")
        files.append(to_0_1_1(f))
    kp = read_nwb(files)
    assert kp.view_names == ["m3v1", "m3v2"]  # both PoseEstimations are "PoseEstimation": the videos' names
    assert list(kp.skeleton.names) == ["ind1_" + j for j in JOINTS]
    assert [v.resolve() for v in kp.videos] == [v.resolve() for v in videos]
    np.testing.assert_array_equal(kp.W, W.astype(np.float32))
    assert not kp.manual.any()


def test_round_trip(tmp_path: Path) -> None:
    videos = frame_folders(tmp_path, ["top", "side"], n=12)
    kp = make_keypoints(videos)
    write_nwb(kp, tmp_path / "x.nwb", rate=25.0)
    back = read_nwb(tmp_path / "x.nwb")
    assert back.view_names == ["top", "side"]
    assert_same_labels(kp, back)  # manual labels come back as manual (training frames)
    np.testing.assert_array_equal(back.S, kp.S)
    assert back.skeleton.bones == kp.skeleton.bones
    assert back.videos == videos
    with pynwb.NWBHDF5IO(str(tmp_path / "x.nwb"), "r", load_namespaces=True) as io:
        pe = io.read().processing["behavior"]["top"]
        np.testing.assert_allclose(pe.pose_estimation_series["nose"].timestamps[:3], [0, 0.04, 0.08])
        assert pe.device.name == "top"


def test_bad_files(tmp_path: Path) -> None:
    write_nwb(make_keypoints(), tmp_path / "x.nwb")
    data = (tmp_path / "x.nwb").read_bytes()
    (tmp_path / "cut.nwb").write_bytes(data[: len(data) // 3])
    (tmp_path / "txt.nwb").write_text("hello")
    nwb = pynwb.NWBFile(session_description="s", identifier="i",
                        session_start_time=datetime.datetime(2024, 1, 1, tzinfo=datetime.UTC))
    with pynwb.NWBHDF5IO(str(tmp_path / "empty.nwb"), "w") as io:
        io.write(nwb)
    for name, needle in (("cut.nwb", "not a readable NWB file"), ("txt.nwb", "not a readable NWB file"),
                         ("none.nwb", "not found"), ("empty.nwb", "nothing to import")):
        with pytest.raises(InputError) as e:
            read_nwb(tmp_path / name)
        assert name in str(e.value) and needle in str(e.value) and "\n" not in str(e.value)


def test_import_of_predictions_only_files(tmp_path: Path, capsys) -> None:
    """`mbw import` of two DLC2NWB files (predictions only): the views' candidates with their
    likelihoods in W_Predictions, no manual labels."""
    from mbw.cli import main
    from mbw.io.zoo import KEY_LIKELIHOOD, load_zoo

    W, conf = _views(2)
    videos = frame_folders(tmp_path, ["m1", "m2"], n=N)
    files = [to_0_1_1(pose_file(tmp_path / f"{v.name}DLC_resnet50_x_ind1.nwb", W[:, [k]], conf[:, [k]], [None], [v],
                                pe_names=["PoseEstimation"], series_prefix="ind1_")) for k, v in enumerate(videos)]
    assert main(["import", *map(str, files), "--out", str(tmp_path / "root")]) == 0
    assert "imported 2 views (m1, m2), 3 joints, 0 manual samples and 24 predicted samples" in capsys.readouterr().out
    zoo = load_zoo(tmp_path / "root" / "annot")
    assert not zoo.manual.any()
    np.testing.assert_array_equal(zoo.W_pred, W.astype(np.float32))
    lik = np.array([[zoo.frames[k][i][KEY_LIKELIHOOD] for k in range(2)] for i in range(N)])
    present = np.isfinite(W).all(-1)
    np.testing.assert_allclose(lik[present], conf[present], rtol=1e-6)


def test_sleap_io_predictions_leaving_out_missing_frames(tmp_path: Path) -> None:
    """sleap-io writes each joint's series without the frames where it is missing (timestamps,
    or a rate where none is missing), one PoseEstimation per video: placed back on their frames."""
    def predictions(kp) -> None:
        kp.manual[:] = False  # all predictions
        kp.W[2:4, 0] = np.nan  # frames without a prediction in one view
        kp.likelihood[2:4, 0] = np.nan

    kp, videos = _sleap_io_nwb(tmp_path / "pred.nwb", "predictions", predictions)
    back = read_nwb(tmp_path / "pred.nwb")
    assert back.view_names == ["camera_0", "camera_1"] and not back.manual.any()
    assert [v.resolve() for v in back.videos] == [v.resolve() for v in videos]
    np.testing.assert_allclose(back.W, kp.W, atol=1e-4)  # frame by frame, gaps where they were
    np.testing.assert_allclose(back.likelihood, kp.likelihood, atol=1e-6)
