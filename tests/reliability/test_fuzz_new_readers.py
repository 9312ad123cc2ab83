"""Fuzzing the interchange readers the way tests/reliability/test_fuzz_readers.py fuzzes the
label readers: random bytes and mutated valid files either load or raise
:class:`mbw.errors.MbwError` with a one-line message, never another exception.

Readers: :func:`mbw.io.slp.read_sleap` (.slp), :func:`mbw.io.dlc.read_dlc_csv` on DeepLabCut
``.h5``, :func:`mbw.io.dlc_project.read_dlc_projects` (config.yaml), :func:`mbw.io.coco.read_coco_views`
(with mbw's likelihood fields), :func:`mbw.io.csv3d.read_csv3d`, :func:`mbw.sync.load_sync` and the
video reader (:class:`mbw.io.frames.VideoSource`: index, first and last frame, random frames).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbw.io.coco import read_coco_views, write_coco_views
from mbw.io.csv3d import read_csv3d, write_csv3d
from mbw.io.dlc import read_dlc_csv
from mbw.io.dlc_project import read_dlc_projects, write_dlc_project
from mbw.io.frames import VideoSource
from mbw.io.interchange import MultiViewKeypoints
from mbw.io.video import write_video
from mbw.skeleton import Skeleton
from mbw.sync import SyncResult, load_sync, save_sync

_spec = importlib.util.spec_from_file_location("_fuzz", Path(__file__).with_name("test_fuzz_readers.py"))
_fuzz = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_fuzz)
FUZZ, mutated, loads_or_mbw_error, _json = _fuzz.FUZZ, _fuzz.mutated, _fuzz.loads_or_mbw_error, _fuzz._json


def _keypoints(videos=None) -> MultiViewKeypoints:
    rng = np.random.default_rng(0)
    W = rng.uniform(1, 60, (6, 2, 3, 2)).astype(np.float32)
    W[2, 1, 1] = np.nan
    manual = np.zeros((6, 2), bool)
    manual[[1, 4]] = True
    lik = np.where(np.isfinite(W).all(-1), rng.uniform(0.1, 1, (6, 2, 3)), np.nan)
    return MultiViewKeypoints(["a", "b"], W, Skeleton(names=("x", "y", "z"), bones=((0, 1),)), manual, lik,
                              videos=videos or [None, None], S=rng.normal(size=(6, 3, 3)))


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> dict[str, bytes | Path]:
    """One valid file of each kind (bytes), and a DeepLabCut project folder."""
    d = tmp_path_factory.mktemp("valid")
    out: dict = {}
    frames = d / "frames"
    for name in ("a", "b"):
        (frames / name).mkdir(parents=True)
        import cv2

        for i in range(6):
            cv2.imwrite(str(frames / name / f"{i}.png"), np.full((8, 8, 3), 40 * i, np.uint8))
    kp = _keypoints([frames / "a", frames / "b"])
    if importlib.util.find_spec("sleap_io"):
        from mbw.io.slp import write_slp

        out["slp"] = write_slp(kp, d / "x.slp").read_bytes()
    if importlib.util.find_spec("tables"):
        from mbw.io.dlc import write_dlc_h5

        write_dlc_h5(d / "x.h5", kp.W[:, 0], kp.likelihood[:, 0], ["x", "y", "z"])
        out["h5"] = (d / "x.h5").read_bytes()
    out["project"] = write_dlc_project(kp, d / "proj")
    out["coco"] = write_coco_views(kp, frames / "labels.json").read_bytes()
    out["frames"] = frames
    out["csv3d"] = write_csv3d(d / "p.csv", kp.S, ["x", "y", "z"]).read_bytes()
    save_sync(SyncResult("CAM_1", {"CAM_2": 3}, {"CAM_2": 1.0}, {"CAM_2": 0.8}), d / "s.json")
    out["sync"] = (d / "s.json").read_bytes()
    rng = np.random.default_rng(0)
    out["mp4"] = write_video(d / "v.mp4", [rng.integers(0, 255, (16, 16, 3), np.uint8) for _ in range(12)],
                             gop=4).read_bytes()
    return out


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_new")


def _blobs(data: bytes) -> st.SearchStrategy[bytes]:
    return st.one_of(st.binary(max_size=400), mutated(data), mutated(data).flatmap(mutated))


@FUZZ
@given(data=st.data())
def test_read_slp(valid, work, data) -> None:
    if "slp" not in valid:
        pytest.skip("sleap-io not installed")
    from mbw.io.slp import read_sleap

    path = work / "x.slp"
    path.write_bytes(data.draw(_blobs(valid["slp"])))
    if loads_or_mbw_error(read_sleap, [path]):
        kp = read_sleap([path])
        assert kp.W.shape[2] == kp.skeleton.num_joints


@settings(parent=FUZZ, max_examples=20)  # each read is a child process (PyTables can crash on damage)
@given(data=st.data())
def test_read_dlc_h5(valid, work, data) -> None:
    if "h5" not in valid:
        pytest.skip("PyTables not installed")
    path = work / "x.h5"
    path.write_bytes(data.draw(_blobs(valid["h5"])))
    if loads_or_mbw_error(read_dlc_csv, path):
        W, lik, names, index = read_dlc_csv(path)
        assert W.shape[1:] == (len(names), 2) and len(index) == len(W)


@FUZZ
@given(data=st.data())
def test_read_dlc_project_config(valid, work, data) -> None:
    proj = work / "proj"
    shutil.rmtree(proj, ignore_errors=True)
    shutil.copytree(valid["project"], proj)
    cfg = (valid["project"] / "config.yaml").read_bytes()
    (proj / "config.yaml").write_bytes(data.draw(st.one_of(_blobs(cfg), st.builds(
        lambda doc: json.dumps(doc).encode(), _json))))
    loads_or_mbw_error(read_dlc_projects, [proj])


@FUZZ
@given(data=st.data())
def test_read_coco_views(valid, work, data) -> None:
    path = valid["frames"] / "fuzz.json"
    path.write_bytes(data.draw(_blobs(valid["coco"])))
    if loads_or_mbw_error(read_coco_views, path):
        kp = read_coco_views(path)
        assert kp.likelihood.shape == kp.W.shape[:3]


@FUZZ
@given(data=st.data())
def test_read_csv3d_and_sync(valid, work, data) -> None:
    path = work / "p.csv"
    path.write_bytes(data.draw(_blobs(valid["csv3d"])))
    if loads_or_mbw_error(read_csv3d, path):
        S, names = read_csv3d(path)
        assert S.shape[1:] == (len(names), 3)
    path = work / "s.json"
    path.write_bytes(data.draw(st.one_of(_blobs(valid["sync"]), st.builds(lambda d: json.dumps(d).encode(),
                                                                          _json))))
    loads_or_mbw_error(load_sync, path)


@FUZZ
@given(data=st.data())
def test_video_reader(valid, work, data) -> None:
    path = work / "v.mp4"
    path.write_bytes(data.draw(_blobs(valid["mp4"])))
    if loads_or_mbw_error(VideoSource, path):
        src = VideoSource(path, cache_size=0)
        for i in data.draw(st.lists(st.integers(0, len(src) - 1), max_size=4)):
            loads_or_mbw_error(src.__getitem__, i)
