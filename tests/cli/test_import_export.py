"""``mbw import`` and ``mbw export``: a DeepLabCut project and a SLEAP file of the synthetic scene
each go through import -> fit -> export; bad inputs are one line, exit 2, nothing written."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import yaml

from mbw.cli import main
from mbw.io.dlc import write_dlc_csv
from mbw.io.frames import ImageFolderSource
from mbw.io.interchange import MultiViewKeypoints
from mbw.io.video import write_video
from mbw.io.zoo import load_zoo

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("_test_fit", Path(__file__).with_name("test_fit.py"))
_fit = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_fit)
TINY, SCENE = _fit.TINY, _fit.SCENE


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The synthetic scene of the fit tests, with each view also as an H.264 video."""
    from mbw.synth import generate_scene, write_scene

    root = tmp_path_factory.mktemp("scene")
    sc = generate_scene(**SCENE)
    write_scene(sc, root / "scene")
    videos = []
    for k in range(sc.num_views):
        src = ImageFolderSource(root / "scene" / "images" / f"CAM_{k + 1}")
        videos.append(write_video(root / "videos" / f"cam{k + 1}.mp4" if (root / "videos").mkdir(exist_ok=True)
                                  is None else None, iter(src), fps=30))
    zoo = load_zoo(root / "scene" / "annot")
    return sc, zoo, videos


def dlc_project(scene, where: Path) -> Path:
    """A DeepLabCut project as a user has it: config.yaml, videos, CollectedData per video."""
    sc, zoo, videos = scene
    names = list(sc.skeleton.names)
    proj = where / "dlc-proj"
    for k, video in enumerate(videos):
        rows = np.flatnonzero(zoo.manual[:, k])
        folder = proj / "labeled-data" / video.stem
        folder.mkdir(parents=True)
        write_dlc_csv(folder / "CollectedData_me.csv", zoo.W_gt[rows, k], None, names, scorer="me",
                      index=[f"labeled-data/{video.stem}/img{r:04d}.png" for r in rows])
    cfg = {"Task": "walk", "scorer": "me", "bodyparts": names, "multianimalproject": False,
           "skeleton": [[names[a], names[b]] for a, b in sc.skeleton.bones],
           "video_sets": {str(v): {"crop": "0, 96, 0, 72"} for v in videos}}
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    return proj


def slp_file(scene, where: Path) -> Path:
    from mbw.io.slp import write_slp

    sc, zoo, videos = scene
    kp = MultiViewKeypoints(view_names=["cam1", "cam2"], W=zoo.W_gt, skeleton=sc.skeleton, manual=zoo.manual,
                            videos=list(videos))
    return write_slp(kp, where / "scene.slp")


def fit(root: Path, run: Path) -> None:
    args = ["fit", "--config", str(REPO / "conf" / "zoo_cpu.yaml"), "--trainer.default_root_dir", str(run),
            *TINY, "--data.init_args.root", str(root)]
    assert main(args) == 0


@pytest.mark.parametrize("make, export_as", [(dlc_project, ("dlc", "csv3d", "nwb")), (slp_file, ("slp", "coco"))])
def test_import_fit_export(scene, tmp_path, tree_hash, capsys, make, export_as) -> None:
    pytest.importorskip("sleap_io")
    from mbw.io.formats import read_source

    sc, zoo, videos = scene
    src = make(scene, tmp_path)
    before = tree_hash(src.parent / "dlc-proj") if src.is_dir() else src.read_bytes()
    root = tmp_path / "root"
    assert main(["import", str(src), "--out", str(root)]) == 0
    assert "imported 2 views (cam1, cam2)" in capsys.readouterr().out
    imported = load_zoo(root / "annot")
    from mbw.io.atomic import default_mode

    assert root.stat().st_mode & 0o777 == default_mode(directory=True)  # not mkdtemp's 0700
    np.testing.assert_array_equal(imported.W_gt, zoo.W_gt)
    assert sorted(p.name for p in (root / "images").iterdir()) == ["CAM_1.mp4", "CAM_2.mp4"]
    run = tmp_path / "run"
    fit(root, run)
    for fmt in export_as:
        out = tmp_path / f"export-{fmt}"
        assert main(["export", str(run), "--format", fmt, "--out", str(out)]) == 0
        assert (out / "skeleton.json").is_file()
    if "dlc" in export_as:
        back = read_source([tmp_path / "export-dlc"], "auto")
    else:
        back = read_source([tmp_path / "export-slp" / "labels.slp"], "auto")
    assert back.num_frames == SCENE["frames"]
    assert back.view_names == ["cam1", "cam2"]  # the names the views had before import
    np.testing.assert_array_equal(back.manual, zoo.manual)  # manual labels stay manual and unchanged
    np.testing.assert_array_equal(back.W[zoo.manual], zoo.W_gt[zoo.manual])
    assert np.isfinite(back.W).all(-1).any(-1).mean() > 0.5  # the run labeled most samples
    lik = back.likelihood[np.isfinite(back.likelihood)]
    assert lik.min() >= 0 and lik.max() <= 1 and (lik < 1).any() and (lik == 1).sum() >= zoo.manual.sum()
    assert [str(v) for v in back.videos] == [str(v.resolve()) for v in videos]
    if "nwb" in export_as:
        from mbw.io.csv3d import read_csv3d
        from mbw.io.nwb import read_nwb

        nwb = read_nwb(tmp_path / "export-nwb" / "labels.nwb")
        np.testing.assert_array_equal(nwb.W, back.W)
        np.testing.assert_array_equal(nwb.likelihood, back.likelihood)
        np.testing.assert_array_equal(nwb.manual, back.manual)
        # and back through `mbw import`: the manual labels as manual labels, the rest as predictions
        assert main(["import", str(tmp_path / "export-nwb" / "labels.nwb"), "--out", str(tmp_path / "re")]) == 0
        again = load_zoo(tmp_path / "re" / "annot")
        assert again.view_names == ["CAM_1", "CAM_2"] and again.num_frames == SCENE["frames"]
        np.testing.assert_array_equal(again.manual, zoo.manual)
        np.testing.assert_array_equal(again.W_gt[zoo.manual], zoo.W_gt[zoo.manual])
        np.testing.assert_array_equal(again.W_pred, nwb.W)
        S, names = read_csv3d(tmp_path / "export-csv3d" / "points3d.csv")
        np.testing.assert_array_equal(S, nwb.S)
        assert names == list(sc.skeleton.names) and np.isfinite(S).all(-1).any()
    else:
        from mbw.io.coco import read_coco_views

        coco = read_coco_views(tmp_path / "export-coco" / "labels.json")
        np.testing.assert_array_equal(coco.W, back.W)
    after = tree_hash(src.parent / "dlc-proj") if src.is_dir() else src.read_bytes()
    assert after == before, "an input file was modified"


def _fails(args: list[str], capsys, *needles: str) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("mbw: error: "), err
    for n in needles:
        assert n in err, err


def test_bad_inputs_are_one_line_and_write_nothing(scene, tmp_path, capsys) -> None:
    sc, zoo, videos = scene
    proj = dlc_project(scene, tmp_path)
    out = tmp_path / "out"
    # a video that ends early: labels beyond its last frame
    short = write_video(tmp_path / "short" / "cam1.mp4" if (tmp_path / "short").mkdir() is None else None,
                        [np.zeros((72, 96, 3), np.uint8)] * 3)
    cfg = yaml.safe_load((proj / "config.yaml").read_text())
    cfg["video_sets"] = {str(short): {}, str(videos[1]): {}}
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    _fails(["import", str(proj), "--out", str(out)], capsys, str(short), "has only 3 frames (it ends early)")
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
    # a truncated video
    cut = tmp_path / "short" / "cut.mp4"
    data = videos[0].read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    (proj / "labeled-data" / "cam1").rename(proj / "labeled-data" / "cut")
    cfg["video_sets"] = {str(cut): {}, str(videos[1]): {}}
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    _fails(["import", str(proj), "--out", str(out)], capsys, str(cut))
    assert not out.exists()
    # a skeleton mismatch between views
    (proj / "labeled-data" / "cut").rename(proj / "labeled-data" / "cam1")
    cfg["video_sets"] = {str(v): {} for v in videos}
    (proj / "config.yaml").write_text(yaml.safe_dump(cfg))
    bad = proj / "labeled-data" / "cam2" / "CollectedData_me.csv"
    write_dlc_csv(bad, zoo.W_gt[:2, 1, :3], None, ["a", "b", "c"])
    _fails(["import", str(proj), "--out", str(out)], capsys, str(bad), "skeleton mismatch between views")
    # a wrongly typed file, an unknown format, a non-empty output folder
    (tmp_path / "labels.slp").write_text("this is not HDF5")
    _fails(["import", str(tmp_path / "labels.slp"), "--out", str(out)], capsys, "labels.slp: not a readable SLP")
    _fails(["import", str(tmp_path / "short"), "--out", str(out)], capsys, "cannot tell the format")
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    _fails(["import", str(tmp_path / "labels.slp"), "--out", str(out)], capsys)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    _fails(["export", str(tmp_path / "norun"), "--format", "slp", "--out", str(tmp_path / "e")], capsys,
           "not a finished run")


def test_import_coco_and_lightning_pose(scene, tmp_path, capsys) -> None:
    """The other two inputs through the command: a COCO file over the scene's frame folders and
    a Lightning Pose project over its videos."""
    from mbw.io.coco import write_coco

    sc, zoo, videos = scene
    images = videos[0].parent.parent / "scene" / "images"
    rows = np.flatnonzero(zoo.manual[:, 0])
    names = [[f"CAM_{k + 1}/{ImageFolderSource(images / f'CAM_{k + 1}').files[r].name}" for r in rows]
             for k in range(2)]
    write_coco(tmp_path / "coco.json", zoo.W_gt[rows], sc.skeleton, names, [(96, 72)] * 2)
    assert main(["import", str(tmp_path / "coco.json"), "--images", str(images), "--out", str(tmp_path / "c")]) == 0
    got = load_zoo(tmp_path / "c" / "annot")
    np.testing.assert_allclose(got.W_gt[rows], zoo.W_gt[rows], rtol=1e-6)
    assert got.num_frames == SCENE["frames"]

    lp = tmp_path / "lp"
    (lp / "videos").mkdir(parents=True)
    for k, view in enumerate(["top", "side"]):
        (lp / "videos" / f"s1_{view}.mp4").symlink_to(videos[k])
        r = np.flatnonzero(zoo.manual[:, k])
        write_dlc_csv(lp / f"CollectedData_{view}.csv", zoo.W_gt[r, k], None, list(sc.skeleton.names),
                      index=[f"labeled-data/s1_{view}/img{i:08d}.png" for i in r])
    assert main(["import", str(lp), "--out", str(tmp_path / "l")]) == 0
    assert "imported 2 views (side, top)" in capsys.readouterr().out
    got = load_zoo(tmp_path / "l" / "annot")
    np.testing.assert_array_equal(got.W_gt[:, 1], zoo.W_gt[:, 0])  # top is CAM_2 (views in name order)
