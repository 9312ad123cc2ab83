"""DeepLabCut projects: export -> import round trip (CSV and .h5), a config DeepLabCut's own
loader accepts, one project per camera, label files given directly, network outputs as
predictions (with labels, or alone), a labeled-data folder as the video, the scorer's labels file
among several, multi-animal projects and skeleton mismatches refused."""

from __future__ import annotations

import ast
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from mbw.errors import InputError
from mbw.io.dlc import read_dlc_csv, write_dlc_csv
from mbw.io.dlc_project import (
    DLC_CONFIG_KEYS,
    read_dlc_files,
    read_dlc_predictions,
    read_dlc_projects,
    write_dlc_project,
)

from .conftest import (
    assert_same_labels,
    dlc_collected_data,
    dlc_network_output,
    frame_folders,
    make_keypoints,
)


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


def test_exported_config_has_only_the_keys_deeplabcut_accepts(tmp_path: Path) -> None:
    """DeepLabCut 3's config loader forbids unknown keys: mbw's extras live in mbw.json, and
    neither a placeholder crop nor a likelihood column of human labels is written."""
    kp = make_keypoints(frame_folders(tmp_path / "frames", ["top", "side"], size=(80, 48)))
    proj = write_dlc_project(kp, tmp_path / "proj")
    cfg = yaml.safe_load((proj / "config.yaml").read_text())
    assert set(cfg) <= DLC_CONFIG_KEYS, set(cfg) - DLC_CONFIG_KEYS
    assert [v["crop"] for v in cfg["video_sets"].values()] == ["0, 80, 0, 48"] * 2  # the frame, as DLC writes it
    extras = json.loads((proj / "mbw.json").read_text())
    assert extras["views"] == ["top", "side"] and extras["pairs"] == [["left_ear", "right_ear"]]
    rows = (proj / "labeled-data" / "top" / "CollectedData_mbw.csv").read_text().splitlines()
    assert rows[2] == "coords," + ",".join(["x", "y"] * 4)
    if importlib.util.find_spec("tables") is not None:
        import pandas as pd

        df = pd.read_hdf(proj / "labeled-data" / "top" / "CollectedData_mbw.h5")
        assert set(df.columns.get_level_values("coords")) == {"x", "y"}
        assert set(pd.read_hdf(proj / "videos" / "topDLC_mbw.h5").columns.get_level_values("coords")) == {
            "x", "y", "likelihood"}
    back = read_dlc_projects([proj])  # the extras come back from mbw.json
    assert back.view_names == ["top", "side"] and back.skeleton == kp.skeleton and back.videos == kp.videos


def test_a_project_mbw_wrote_before_the_side_file_still_reads(tmp_path: Path) -> None:
    kp = make_keypoints(frame_folders(tmp_path / "frames", ["top", "side"]))
    proj = write_dlc_project(kp, tmp_path / "proj")
    extras = json.loads((proj / "mbw.json").read_text())
    (proj / "mbw.json").unlink()
    cfg = yaml.safe_load((proj / "config.yaml").read_text())
    cfg.update({f"mbw_{k}": v for k, v in extras.items()})
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    back = read_dlc_projects([proj])
    assert back.view_names == ["top", "side"] and back.skeleton == kp.skeleton


def _released_config_keys(root: Path) -> set[str]:
    """The keys of DeepLabCut's ProjectConfig, read from its source (importing deeplabcut needs
    its whole dependency set): annotated fields, the base's config_version and field aliases."""
    keys: set[str] = set()
    for file, cls in [("project_config.py", "ProjectConfig"), ("base_config.py", "DLCVersionedConfig")]:
        tree = ast.parse((root / "core" / "config" / file).read_text())
        node = next(n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == cls)
        for st in node.body:
            if isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name) and not st.target.id.startswith("_"):
                keys.add(st.target.id)
                for kw in ast.walk(st):
                    if isinstance(kw, ast.Dict):
                        for k, v in zip(kw.keys, kw.values):
                            if isinstance(k, ast.Constant) and k.value == "aliases" and isinstance(v, ast.List):
                                keys |= {e.value for e in v.elts if isinstance(e, ast.Constant)}
    return keys


def _installed_deeplabcut() -> Path:
    """The installed deeplabcut package's folder (found, not imported); skips without one that
    has the pydantic project config (3.0 and later)."""
    spec = importlib.util.find_spec("deeplabcut")
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("deeplabcut is not installed")
    root = Path(list(spec.submodule_search_locations)[0])
    if not (root / "core" / "config" / "project_config.py").is_file():
        pytest.skip("this deeplabcut has no pydantic project config (before 3.0)")
    return root


def test_key_list_matches_the_released_deeplabcut() -> None:
    """Optional: with DeepLabCut installed (``pip install --no-deps deeplabcut==3.0.2`` is enough:
    only its source is read), mbw's copy of the config key list is the released one."""
    root = _installed_deeplabcut()
    assert _released_config_keys(root) == set(DLC_CONFIG_KEYS)


def _predictions(kp, k: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """A network's output for view ``k`` of ``kp``: every frame near the truth, with likelihoods."""
    rng = np.random.default_rng(seed)
    W = np.nan_to_num(kp.W[:, k], nan=30.0) + rng.normal(0, 0.5, kp.W[:, k].shape).astype(np.float32)
    return W, rng.uniform(0.2, 1.0, W.shape[:2]).astype(np.float32)


def test_network_output_given_as_a_file_is_predictions_not_labels(tmp_path: Path, capsys) -> None:
    pytest.importorskip("tables")
    kp = make_keypoints()
    videos = frame_folders(tmp_path / "frames", ["top", "side"])
    names = list(kp.skeleton.names)
    files = [dlc_network_output(tmp_path / f"{v}DLC_resnet50_walkJan1shuffle1_1000.h5", *_predictions(kp, k), names)
             for k, v in enumerate(["top", "side"])]
    back = read_dlc_files(files, videos)
    assert not back.manual.any()  # a network's frames are candidates, never manual labels
    W, lik = _predictions(kp, 0)
    np.testing.assert_array_equal(back.W[:, 0], W)
    np.testing.assert_allclose(back.likelihood[:, 0], lik)
    assert "network output, read as predictions" in capsys.readouterr().err
    # human labels beside it stay manual
    labels = dlc_collected_data(tmp_path / "CollectedData_me.csv", kp.W[[1, 7], 1], [1, 7], names, "me", "side")
    back = read_dlc_files([files[0], labels], videos)
    assert not back.manual[:, 0].any() and back.manual[:, 1].tolist() == [i in (1, 7) for i in range(12)]


def test_project_with_labels_and_network_outputs(tmp_path: Path) -> None:
    """CollectedData are the manual samples; the network's videos/<video>DLC_*.h5 fill the rest
    as candidates with their likelihood."""
    pytest.importorskip("tables")
    kp = make_keypoints()
    names = list(kp.skeleton.names)
    proj = tmp_path / "walk-me-2025-01-01"
    videos = frame_folders(proj / "videos", ["top", "side"])
    for k, v in enumerate(["top", "side"]):
        dlc_collected_data(proj / "labeled-data" / v / "CollectedData_me.csv", kp.W[[1, 7], k], [1, 7], names, "me", v)
        dlc_network_output(proj / "videos" / f"{v}DLC_resnet50_walkJan1shuffle1_1000.h5", *_predictions(kp, k), names)
    (proj / "config.yaml").write_text(yaml.safe_dump({"Task": "walk", "scorer": "me", "bodyparts": names,
                                                      "video_sets": {str(v): {} for v in videos}}))
    back = read_dlc_projects([proj])
    assert back.view_names == ["side", "top"] and back.manual.sum(0).tolist() == [2, 2]
    W, lik = _predictions(kp, 1)
    np.testing.assert_array_equal(back.W[[1, 7], 0], kp.W[[1, 7], 1])
    assert np.flatnonzero(back.manual[:, 0]).tolist() == [1, 7]
    np.testing.assert_array_equal(back.W[2, 0], W[2])
    np.testing.assert_allclose(back.likelihood[2, 0], lik[2])


@pytest.mark.parametrize("layout", ["folder", "project"])
def test_predictions_alone(tmp_path: Path, capsys, layout: str) -> None:
    """The videos and their network outputs, without a labeled frame: a plain folder (as
    analyze_videos leaves it) or a project with an empty labeled-data."""
    pytest.importorskip("tables")
    kp = make_keypoints()
    names = list(kp.skeleton.names)
    where = tmp_path / "videos"
    videos = frame_folders(where, ["cam2", "cam1"])
    for k, v in enumerate(["cam1", "cam2"]):
        dlc_network_output(where / f"{v}DLC_resnet50_walkJan1shuffle1_1000.h5", *_predictions(kp, k), names)
    if layout == "folder":
        back = read_dlc_predictions(where)
    else:
        (tmp_path / "labeled-data").mkdir()
        (tmp_path / "config.yaml").write_text(yaml.safe_dump({"Task": "walk", "scorer": "me", "bodyparts": names}))
        back = read_dlc_projects([tmp_path])
    assert back.view_names == ["cam1", "cam2"] and back.videos == [videos[1], videos[0]]
    assert not back.manual.any() and back.skeleton.pairs == ((1, 2),)  # left/right from the names
    np.testing.assert_array_equal(back.W[:, 1], _predictions(kp, 1)[0])
    assert "as predictions" in capsys.readouterr().err


def test_labeled_data_folder_as_the_video_maps_frames_by_number(tmp_path: Path) -> None:
    """img005.png is frame 5 wherever it is in the folder: each label lands on its own image."""
    import cv2

    kp = make_keypoints(n=40)
    names = list(kp.skeleton.names)
    frames = [6, 33, 36]
    folders = []
    for v in ["cam1", "cam2"]:
        d = tmp_path / "labeled-data" / v
        d.mkdir(parents=True)
        for f in [2, *frames]:  # one more image than labels, so positions differ from numbers
            cv2.imwrite(str(d / f"img{f:03d}.png"), np.full((8, 8, 3), f, np.uint8))
        folders.append(d)
    files = [dlc_collected_data(folders[k] / "CollectedData_me.csv", kp.W[frames, k], frames, names, "me", v)
             for k, v in enumerate(["cam1", "cam2"])]
    back = read_dlc_files(files, folders)
    np.testing.assert_array_equal(back.W[1:4], kp.W[frames])  # the positions of img006, img033, img036
    assert not back.manual[0].any() and back.manual[1:].all()
    # labels from another folder's numbering are placed by number too (frame_0006.png is frame 6)
    other = tmp_path / "frames"
    other.mkdir()
    for f in range(40):
        cv2.imwrite(str(other / f"frame_{f:04d}.png"), np.zeros((8, 8, 3), np.uint8))
    back = read_dlc_files(files[:1], [other])
    np.testing.assert_array_equal(back.W[frames, 0], kp.W[frames, 0])
    # views whose folders hold different frames are refused, naming the first difference
    (folders[1] / "img002.png").rename(folders[1] / "img003.png")
    with pytest.raises(InputError, match=r"cam2: image 1 is frame 3 but image 1 of .*cam1 is frame 2"):
        read_dlc_files(files, folders)
    # a label without its image
    (folders[0] / "img033.png").unlink()
    with pytest.raises(InputError, match=r"CollectedData_me.csv: row labeled-data/cam1/img033.png: .* no image of "
                       r"frame 33"):
        read_dlc_files(files[:1], folders[:1])


def test_the_project_scorers_labels_are_read_among_several(tmp_path: Path, capsys) -> None:
    kp = make_keypoints()
    names = list(kp.skeleton.names)
    proj = tmp_path / "proj"
    videos = frame_folders(proj / "videos", ["top"])
    folder = proj / "labeled-data" / "top"
    dlc_collected_data(folder / "CollectedData_alice.csv", kp.W[[1], 0], [1], names, "alice", "top")
    dlc_collected_data(folder / "CollectedData_bob.csv", kp.W[[7], 0], [7], names, "bob", "top")
    cfg = {"Task": "walk", "scorer": "bob", "bodyparts": names, "video_sets": {str(videos[0]): {}}}
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    back = read_dlc_projects([proj])  # "bob" is first neither in name order nor in the folder
    assert np.flatnonzero(back.manual[:, 0]).tolist() == [7]
    assert "read CollectedData_bob.csv (the project's scorer 'bob'); left out CollectedData_alice" in \
        capsys.readouterr().err
    del cfg["scorer"]
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(InputError, match=r"top: 2 labels files \(CollectedData_alice, CollectedData_bob\) and the "
                       r"config names no scorer"):
        read_dlc_projects([proj])


def test_deeplabcuts_own_config_loader_opens_the_export(tmp_path: Path, monkeypatch) -> None:
    """Optional: DeepLabCut 3's ProjectConfig (pydantic, extra keys forbidden) loads our
    config.yaml. Its package __init__ imports the whole toolbox, so only its config modules are
    loaded, under empty parent packages (restored afterwards)."""
    import sys
    import types

    root = _installed_deeplabcut()
    pytest.importorskip("pydantic")
    pytest.importorskip("ruamel.yaml")
    for name in [m for m in sys.modules if m == "deeplabcut" or m.startswith("deeplabcut.")]:
        monkeypatch.delitem(sys.modules, name)
    for name, sub in [("deeplabcut", root), ("deeplabcut.core", root / "core"),
                      ("deeplabcut.core.config", root / "core" / "config")]:
        package = types.ModuleType(name)
        package.__path__ = [str(sub)]
        monkeypatch.setitem(sys.modules, name, package)
    try:
        from deeplabcut.core.config.project_config import ProjectConfig

        kp = make_keypoints(frame_folders(tmp_path / "frames", ["top", "side"]))
        proj = write_dlc_project(kp, tmp_path / "proj")
        cfg = ProjectConfig.from_yaml(proj / "config.yaml")
        assert list(cfg.bodyparts) == list(kp.skeleton.names) and cfg.scorer == "mbw"
        bad = yaml.safe_load((proj / "config.yaml").read_text()) | {"mbw_views": ["top", "side"]}
        (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
        with pytest.raises(Exception, match="mbw_views"):  # what the export wrote before mbw.json
            ProjectConfig.from_yaml(tmp_path / "bad.yaml")
    finally:  # the modules it imported go too (monkeypatch puts back only what it replaced)
        for name in [m for m in sys.modules if m.startswith("deeplabcut.core.config.")]:
            del sys.modules[name]
