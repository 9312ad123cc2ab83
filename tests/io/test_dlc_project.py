"""DeepLabCut projects: export -> import round trip (CSV and .h5), one project per camera,
label files given directly, multi-animal projects and skeleton mismatches refused."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from mbw.errors import InputError
from mbw.io.dlc import read_dlc_csv, write_dlc_csv
from mbw.io.dlc_project import read_dlc_files, read_dlc_projects, write_dlc_project

from .conftest import assert_same_labels, frame_folders, make_keypoints


def test_round_trip_manual_labels_predictions_likelihood_and_skeleton(tmp_path: Path) -> None:
    kp = make_keypoints(frame_folders(tmp_path / "frames", ["top", "side"]))
    proj = write_dlc_project(kp, tmp_path / "proj")
    cfg = yaml.safe_load((proj / "config.yaml").read_text())
    assert cfg["bodyparts"] == list(kp.skeleton.names) and cfg["skeleton"][0] == ["nose", "left_ear"]
    back = read_dlc_projects([proj])
    assert back.view_names == ["top", "side"] and back.videos == kp.videos
    assert_same_labels(kp, back)
    assert back.skeleton == kp.skeleton
    # the manual labels alone, as DeepLabCut's CollectedData file
    W, lik, names, index = read_dlc_csv(proj / "labeled-data" / "top" / "CollectedData_mbw.csv")
    assert index == ["labeled-data/top/img00001.png", "labeled-data/top/img00007.png"]
    np.testing.assert_array_equal(W, kp.W[[1, 7], 0])
    pngs = sorted(p.name for p in (proj / "labeled-data" / "top").glob("*.png"))
    assert pngs == ["img00001.png", "img00007.png"]  # the labeled frames, for DeepLabCut's GUI


def test_h5_only_project_reads_the_same(tmp_path: Path) -> None:
    pytest.importorskip("tables")
    kp = make_keypoints(frame_folders(tmp_path / "frames", ["top", "side"]))
    proj = write_dlc_project(kp, tmp_path / "proj")
    for csv in proj.rglob("*.csv"):
        csv.unlink()
    assert_same_labels(kp, read_dlc_projects([proj]))


def test_one_project_per_camera(tmp_path: Path) -> None:
    kp = make_keypoints(frame_folders(tmp_path / "frames", ["top", "side"]))
    proj = write_dlc_project(kp, tmp_path / "proj")
    projects = []
    for k in range(2):
        p = tmp_path / f"cam{k + 1}"
        shutil.copytree(proj, p)
        other = kp.view_names[1 - k]
        shutil.rmtree(p / "labeled-data" / other)
        for f in (p / "videos").glob(f"{other}DLC*"):
            f.unlink()
        projects.append(p)
    back = read_dlc_projects(projects)
    assert back.view_names == ["cam1", "cam2"]
    assert_same_labels(kp, back)
    with pytest.raises(InputError, match=r"labeled-data: 2 labeled videos: with one project per camera"):
        read_dlc_projects([proj, projects[0]])


def test_label_files_with_videos(tmp_path: Path) -> None:
    kp = make_keypoints()
    videos = frame_folders(tmp_path / "frames", ["top", "side"])
    files = []
    for k in range(2):
        rows = np.flatnonzero(kp.manual[:, k])
        files.append(tmp_path / f"v{k}.csv")
        write_dlc_csv(files[-1], kp.W[rows, k], None, list(kp.skeleton.names),
                      index=[f"labeled-data/v/img{r:04d}.png" for r in rows])
    back = read_dlc_files(files, videos)
    assert back.view_names == ["top", "side"] and back.skeleton.pairs == ((1, 2),)  # left/right from names
    np.testing.assert_array_equal(back.W[[1, 7]], kp.W[[1, 7]])
    write_dlc_csv(files[1], kp.W[[1], 1, :3], None, ["nose", "left_ear", "right_ear"])
    with pytest.raises(InputError, match=r"v1.csv: skeleton mismatch between views"):
        read_dlc_files(files, videos)


def test_multi_animal_project_is_refused(tmp_path: Path) -> None:
    kp = make_keypoints(frame_folders(tmp_path / "frames", ["top", "side"]))
    proj = write_dlc_project(kp, tmp_path / "proj")
    cfg = yaml.safe_load((proj / "config.yaml").read_text())
    cfg["multianimalproject"] = True
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(InputError, match=r"config.yaml: multi-animal DeepLabCut project"):
        read_dlc_projects([proj])
