"""``mbw fit`` through the real LightningCLI: every config in conf/ at a tiny size, outputs, errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import lightning  # at import its log handlers take sys.stderr: the real one here, not one test's capsys
import numpy as np
import pytest

from mbw.cli import main
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.io.zoo import load_zoo
from mbw.labels import LabelSet

REPO = Path(__file__).resolve().parents[2]
#: the shipped configs (conf/parts/ holds pieces they compose, not configs)
CONFS = sorted(p.relative_to(REPO / "conf").as_posix() for p in (REPO / "conf").rglob("*.yaml")
               if p.parent.name != "parts")

#: overrides that make any config tiny (seconds on a CPU)
TINY = [
    "--bootstrap.iterations", "1",
    "--bootstrap.epochs_per_iteration", "1",
    "--bootstrap.filter.config.training.max_steps", "20",
    "--bootstrap.filter.config.training.steps_per_epoch", "10",
    "--bootstrap.report_video_frames", "8",
    "--trainer.limit_train_batches", "2",
    "--trainer.limit_val_batches", "1",
    "--trainer.accelerator", "cpu",
    "--trainer.precision", "32",
    "--trainer.enable_progress_bar", "false",
    "--model.init_args.backbone", "hrnet_tiny_w8",
    "--model.init_args.codec.input_size", "64",
    "--model.init_args.codec.heatmap_size", "16",
    "--data.init_args.batch_size", "4",
    "--data.init_args.num_workers", "0",
]
SCENE = dict(views=2, frames=40, size=(96, 72), seed=0, label_fraction=0.1)


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    from mbw.synth import generate_scene, write_scene

    out = tmp_path_factory.mktemp("scene") / "scene"
    write_scene(generate_scene(**SCENE), out)
    return out


def _dlc_inputs(scene_dir: Path, tmp: Path) -> list[str]:
    from mbw.io.dlc import write_dlc_csv

    zoo = load_zoo(scene_dir / "annot")
    names = [f"j{i}" for i in range(zoo.num_joints)]
    csvs = []
    for v, view in enumerate(zoo.view_names):
        rows = np.nonzero(zoo.manual[:, v])[0]
        path = tmp / f"{view}.csv"
        write_dlc_csv(path, zoo.W_gt[rows, v], np.ones((len(rows), zoo.num_joints)), names,
                      index=[f"labeled-data/{view}/img{r:04d}.png" for r in rows])
        csvs.append(str(path))
    videos = [str(scene_dir / "images" / v) for v in zoo.view_names]
    return ["--data.init_args.videos", "[" + ",".join(videos) + "]",
            "--data.init_args.labels", "[" + ",".join(csvs) + "]"]


def _data_args(conf: str, scene_dir: Path, tmp: Path, cache: Path) -> list[str]:
    if "deeplabcut" in conf:
        return _dlc_inputs(scene_dir, tmp)
    if "demo" in conf:
        # demo_human.yaml runs here on the same 2-view quadruped scene as demo.yaml, so that the
        # checks below compare against scene_dir; its own scene is tested in
        # tests/datamodules/test_synthetic.py
        same = (["--data.init_args.category", "quadruped", "--data.init_args.cameras", "handheld",
                 "--data.init_args.views", "2"] if "human" in conf else [])
        return ["--data.init_args.frames", str(SCENE["frames"]), "--data.init_args.width", "96",
                "--data.init_args.height", "72", "--data.init_args.label_fraction", "0.1",
                "--data.init_args.cache_dir", str(cache), *same]
    return ["--data.init_args.root", str(scene_dir)]


@pytest.mark.slow
@pytest.mark.parametrize("conf", CONFS)
def test_every_config_runs_end_to_end(conf, scene_dir, tmp_path, tree_hash):
    from mbw.models.detector import load_detector

    run = tmp_path / "run"
    before = tree_hash(scene_dir)
    args = ["fit", "--config", str(REPO / "conf" / conf), "--trainer.default_root_dir", str(run),
            *TINY, *_data_args(conf, scene_dir, tmp_path, tmp_path / "cache")]
    assert main(args) == 0
    assert tree_hash(scene_dir) == before, "an input file was modified"
    src, out = load_zoo(scene_dir / "annot"), load_zoo(run / "labels")
    assert out.num_views == 2 and out.num_frames == SCENE["frames"]
    for key in ("W_Predictions", "S_Pred", "BBox", "confidence", "uncertainty"):
        assert key in out.frames[0][0]
    for name in out.view_names:
        assert (run / "labels" / f"{name}.csv").is_file()
    # the 3D's unit: its median bone length is 1 (without bones, its median joint spread)
    from mbw.metrics import median_bone_length, median_spread
    from mbw.skeleton import Skeleton

    S = np.stack([np.asarray(f["S_Pred"]) for f in out.frames[0]])
    bones = Skeleton.load(run / "labels" / "skeleton.json").bones
    assert (median_bone_length(S, bones) if bones else median_spread(S)) == pytest.approx(1.0, rel=1e-4)
    # manual labels: kept, accepted, and (for MBW-Zoo input) bit-identical in W_GT
    np.testing.assert_allclose(out.W_pred[src.manual], src.W_gt[src.manual], atol=1e-4)
    assert out.confidence[src.manual].all()
    if "zoo" in conf:
        for v in range(2):
            for i in range(SCENE["frames"]):
                assert src.frames[v][i]["W_GT"].tobytes() == out.frames[v][i]["W_GT"].tobytes()
    last = LabelSet.load(run / "iterations" / "iter_01" / "labels.npz")
    assert last.accepted[last.manual].all()
    detector = load_detector(run / "detector.ckpt")
    assert detector.hparams.num_joints == src.num_joints
    # the codec the run was configured with (TINY's sizes, the config's sigma) is the checkpoint's
    assert detector.codec == HeatmapCodec(64, 16, _config(conf)["model"]["init_args"]["codec"]["sigma"])
    assert (run / "frames_to_label.csv").read_text().startswith("rank,frame")
    assert (run / "checkpoints" / "last.ckpt").is_file()
    if conf == "demo.yaml":  # the nested prior Trainers report into the run's TensorBoard
        tags = _scalar_tags(run / "lightning_logs")
        assert {"prior/iter_00/train_loss", "prior/iter_01/train_loss", "bootstrap/labeled_fraction"} <= tags
    if conf == "zoo_cpu.yaml":
        # --resume after a finished run: nothing to do, nothing changes
        before = (run / "labels" / "CAM_1.pkl").read_bytes()
        assert main([*args, "--resume"]) == 0
        assert (run / "labels" / "CAM_1.pkl").read_bytes() == before


def _config(conf: str) -> dict:
    import yaml

    return yaml.safe_load((REPO / "conf" / conf).read_text())


def _scalar_tags(logdir: Path) -> set[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    for events in logdir.rglob("events.out.tfevents.*"):
        acc = EventAccumulator(str(events))
        acc.Reload()
        tags |= set(acc.Tags()["scalars"])
    return tags


def _fit_subprocess(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mbw", "fit", *args], capture_output=True, text=True,
                          timeout=300, cwd=REPO)


def test_missing_data_folder_is_one_line_exit_2(tmp_path):
    r = _fit_subprocess("--config", "conf/zoo_cpu.yaml", "--data.init_args.root", str(tmp_path / "nope"),
                        "--trainer.default_root_dir", str(tmp_path / "run"))
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert "nope" in last and "not found" in last


def test_unknown_config_key_exit_2(tmp_path):
    r = _fit_subprocess("--config", "conf/demo.yaml", "--bootstrap.no_such_key", "1",
                        "--trainer.default_root_dir", str(tmp_path / "run"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "no_such_key" in r.stderr


class _Timed(float):
    result: subprocess.CompletedProcess


def _child_cpu(fn, *args) -> _Timed:
    """The CPU seconds (user + system) of the subprocess ``fn(*args)`` runs; ``.result`` is its result."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = fn(*args)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = _Timed((after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime))
    out.result = result
    return out


@pytest.fixture(scope="module")
def lightning_import_cpu() -> float:
    """CPU seconds of ``import lightning.pytorch.cli`` in a fresh interpreter (what every ``mbw fit`` pays)."""
    return float(_child_cpu(subprocess.run, [sys.executable, "-c", "import lightning.pytorch.cli"]))


@pytest.mark.parametrize("bad, says", [
    (["--bootstrap.filter.config.scoring.mode", "bogus"], "config.scoring.mode"),
    (["--bootstrap.filter.config.scoring.reduce", "bogus"], "unknown score reduction 'bogus'"),
    (["--bootstrap.filter.config.training.loss", "l1"], '"config.training.loss"'),
    (["--bootstrap.filter.config.threshold.mode", "bogus"], '"config.threshold.mode"'),
    (["--bootstrap.filter", "TomasiKanadeFilter", "--bootstrap.filter.threshold.mode", "bogus"],
     'bootstrap.filter (mbw.filters.TomasiKanadeFilter): Parser key "threshold.mode"'),
    (["--bootstrap.filter", "bogus"], '"bootstrap.filter"'),
    (["--bootstrap.flow.merge", "bogus"], "bootstrap.flow.merge"),
    (["--bootstrap.flow.backend", "raft"], "flow backend 'raft' needs weights"),
    (["--data.init_args.category", "bogus"], "category"),
    (["--data.init_args.frames", "0"], "synthetic scene: frames must be an integer >= 2, got 0"),
])
def test_a_bad_choice_exits_2_when_parsed(bad, says, tmp_path, lightning_import_cpu):
    """A choice that cannot work stops when the config is read: one line, exit 2, in seconds,
    before the data or anything else is touched (the scene is never generated). The time is the
    command's CPU time (mostly importing torch and Lightning), so that a loaded machine does not
    make the test fail: importing Lightning alone takes 4-8 s of it on a shared 2-core box. Under
    load the child's CPU time grows faster than the bare import's (14.2 s against 7.7 s, where a
    quiet run took 10.8 against 8.3), so the bound is twice that import plus 5 s: still far below
    building the scene, the work that must not happen."""
    cpu = _child_cpu(_fit_subprocess, "--config", "conf/demo.yaml", *bad, "--trainer.default_root_dir",
                     str(tmp_path / "run"), "--data.init_args.cache_dir", str(tmp_path / "scenes"))
    r = cpu.result
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [line for line in r.stderr.strip().splitlines() if not line.startswith("Seed set to")]
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr[-2000:]
    assert lines[0].startswith("mbw: error: ") and says in lines[0]
    assert cpu < 2 * lightning_import_cpu + 5.0, f"{cpu:.1f} s of CPU ({lightning_import_cpu:.1f} s to import)"
    assert not (tmp_path / "run").exists() and not (tmp_path / "scenes").exists()


def test_zero_manual_labels_exit_2(scene_dir, tmp_path):
    import shutil

    from mbw.io.zoo import read_view, write_view

    bad = tmp_path / "scene"
    shutil.copytree(scene_dir, bad)
    for p in (bad / "annot").glob("CAM_*.pkl"):
        frames = read_view(p)
        for f in frames:
            f["W_GT"] = np.full_like(f["W_GT"], np.nan)
        write_view(p, frames)
    r = _fit_subprocess("--config", "conf/zoo_cpu.yaml", "--data.init_args.root", str(bad),
                        "--trainer.default_root_dir", str(tmp_path / "run"))
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert "manual" in r.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "run" / "iterations").exists()


@pytest.mark.slow
def test_ddp_on_two_cpu_processes_finishes_with_one_consistent_result(scene_dir, tmp_path):
    """``--trainer.devices 2 --trainer.strategy ddp`` (gloo on CPU): both ranks go through every
    iteration, rank 0 writes, and the run exits (a checkpoint saved by rank 0 alone used to leave
    it waiting on the other rank forever)."""
    import os
    import signal

    from mbw.models.detector import load_detector

    run = tmp_path / "run"
    args = [sys.executable, "-m", "mbw", "fit", "--config", "conf/zoo_cpu.yaml", "--trainer.default_root_dir",
            str(run), *TINY, "--bootstrap.iterations", "2", "--bootstrap.report",
            "false", "--data.init_args.root", str(scene_dir), "--trainer.devices", "2", "--trainer.strategy", "ddp"]
    proc = subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        _, stderr = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the launcher and the rank it started
        proc.communicate()
        pytest.fail("the DDP run did not exit within 240 s")
    assert proc.returncode == 0, stderr[-3000:]
    assert "Traceback" not in stderr
    out = load_zoo(run / "labels")
    src = load_zoo(scene_dir / "annot")
    assert out.num_frames == SCENE["frames"] and out.num_views == 2
    np.testing.assert_allclose(out.W_pred[src.manual], src.W_gt[src.manual], atol=1e-4)
    assert sorted(p.name for p in (run / "iterations").iterdir()) == ["iter_00", "iter_01", "iter_02"]
    final = LabelSet.load(run / "iterations" / "iter_02" / "labels.npz")
    assert np.array_equal(final.complete, out.confidence)  # the written flag: every joint trusted
    assert load_detector(run / "detector.ckpt").hparams.num_joints == src.num_joints


def test_the_loop_is_a_top_level_section_and_derives_the_epochs(capsys):
    """``--print_config`` shows ``bootstrap:``; ``max_epochs`` follows from it and cannot be set apart."""
    import yaml

    with pytest.raises(SystemExit) as exc:
        main(["fit", "--config", str(REPO / "conf" / "demo.yaml"), "--bootstrap.iterations", "3",
              "--bootstrap.filter.config.training.max_steps", "300", "--print_config"])
    assert exc.value.code in (0, None)
    cfg = yaml.safe_load(capsys.readouterr().out)
    assert cfg["bootstrap"]["iterations"] == 3
    assert cfg["bootstrap"]["filter"]["class_path"] == "mbw.prior.ShapePriorFilter"
    assert cfg["bootstrap"]["filter"]["init_args"]["config"]["training"]["max_steps"] == 300
    assert cfg["bootstrap"]["flow"]["merge"] == "error"  # every flow setting is in the section
    assert cfg["trainer"]["callbacks"] is None
    assert "max_epochs" not in cfg["trainer"]  # derived, not a setting


def _dataclass_sections(cls: type, prefix: str) -> list[str]:
    """Dotted keys of every dataclass-typed argument of ``cls`` (and of their fields), recursively."""
    import dataclasses
    import inspect
    import typing

    hints = typing.get_type_hints(cls.__init__ if not dataclasses.is_dataclass(cls) else cls)
    names = ([p for p in inspect.signature(cls.__init__).parameters if p != "self"]
             if not dataclasses.is_dataclass(cls) else [f.name for f in dataclasses.fields(cls)])
    out = []
    for name in names:
        t = hints.get(name)
        if isinstance(t, type) and dataclasses.is_dataclass(t):
            out += [f"{prefix}.{name}", *_dataclass_sections(t, f"{prefix}.{name}")]
    return out


@pytest.mark.parametrize("conf", CONFS)
def test_print_config_shows_every_loop_setting(conf, capsys):
    """No section of ``bootstrap:`` is ``null`` (filled in later by code): the printed config, and
    so the saved config.yaml, holds every value in force, the filter's own settings included."""
    import importlib

    import yaml

    from mbw.bootstrap.callback import BootstrapCallback

    with pytest.raises(SystemExit) as exc:
        main(["fit", "--config", str(REPO / "conf" / conf), "--print_config"])
    assert exc.value.code in (0, None)
    cfg = yaml.safe_load(capsys.readouterr().out)
    module, _, name = cfg["bootstrap"]["filter"]["class_path"].rpartition(".")
    filter_cls = getattr(importlib.import_module(module), name)
    sections = (_dataclass_sections(BootstrapCallback, "bootstrap")
                + _dataclass_sections(filter_cls, "bootstrap.filter.init_args"))
    assert {"bootstrap.filter.init_args.config", "bootstrap.filter.init_args.config.training", "bootstrap.flow",
            "bootstrap.select", "bootstrap.select.likelihood", "bootstrap.boxes"} <= set(sections)
    for key in sections:
        value = cfg
        for part in key.split("."):
            value = value[part]
        assert isinstance(value, dict) and value, f"{conf}: {key} is {value!r}"
    # the detector's codec is printed once, in full, on the detector (the DataModule's is linked)
    assert cfg["model"]["init_args"]["codec"] == _config(conf)["model"]["init_args"]["codec"]
    assert "codec" not in cfg["data"]["init_args"]
    loose = {"input_size", "heatmap_size", "sigma"}
    assert not loose & set(cfg["data"]["init_args"]) and not loose & set(cfg["model"]["init_args"])


def test_the_detectors_codec_reaches_the_datamodule(scene_dir, tmp_path, monkeypatch):
    """Set once on the detector, the codec is the DataModule's too: through the real CLI, up to
    the point where training would start, and the crops are made with it."""
    seen: dict = {}
    monkeypatch.setattr(lightning.pytorch.Trainer, "fit",
                        lambda self, model, datamodule=None, **kw: seen.update(model=model, data=datamodule))
    assert main(["fit", "--config", str(REPO / "conf" / "zoo_cpu.yaml"), "--data.init_args.root", str(scene_dir),
                 "--trainer.default_root_dir", str(tmp_path / "run"), "--model.init_args.codec.input_size", "96",
                 "--model.init_args.codec.heatmap_size", "24", "--model.init_args.codec.sigma", "2.5"]) == 0
    codec = HeatmapCodec(96, 24, 2.5)
    assert seen["model"].codec == codec and seen["data"].codec == codec
    item = seen["data"].crop_dataset(seen["data"].labeled_samples("all")[:1], augment=False)[0]
    assert item["image"].shape == (3, 96, 96) and item["heatmap"].shape[-2:] == (24, 24)


@pytest.mark.parametrize("bad, says", [
    (["--data.init_args.codec.sigma", "3"],
     "data.init_args.codec is the detector's codec: set model.init_args.codec instead"),
    (["--data.init_args.input_size", "64"], "Option 'input_size' is not accepted"),
    (["--model.init_args.codec.heatmap_size", "400"],
     "model.init_args.codec: heatmap_size (400) must not exceed input_size (128)"),
    (["--model.init_args.codec.sigma", "0"], "model.init_args.codec: sigma must be a finite number > 0"),
    (["--model.init_args.head_channels", "0"], "model: head_channels must be >= 1 or None, got 0"),
    (["--model.init_args.codec.input_size", "112", "--model.init_args.codec.heatmap_size", "28"],
     "model: codec.input_size must be a multiple of 32 (the stride of the HRNet backbone's coarsest branch), got 112"),
])
def test_a_second_or_bad_codec_or_head_is_one_line_exit_2(bad, says, tmp_path, capsys):
    rc = main(["fit", "--config", str(REPO / "conf" / "demo.yaml"), *bad, "--trainer.default_root_dir",
               str(tmp_path / "run"), "--data.init_args.cache_dir", str(tmp_path / "scenes")])
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("Seed set to")]
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("mbw: error: ") and says in err[0], err[0]
    assert not (tmp_path / "run").exists() and not (tmp_path / "scenes").exists()


@pytest.mark.parametrize("key, says", [
    ("max_epochs", "trainer.max_epochs is derived from bootstrap.iterations, bootstrap.epochs_per_iteration"),
    ("reload_dataloaders_every_n_epochs",
     "trainer.reload_dataloaders_every_n_epochs is derived from bootstrap.epochs_per_iteration: set those instead"),
])
def test_setting_a_derived_trainer_key_is_one_line_exit_2(key, says, tmp_path, capsys):
    rc = main(["fit", "--config", str(REPO / "conf" / "demo.yaml"), f"--trainer.{key}", "5",
               "--trainer.default_root_dir", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert says in err[0], err[0]
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("bad, says", [
    (["--model.init_args.num_joints", "5"],
     "model.init_args.num_joints is 5 but is linked from data.num_joints, which is 20: "
     "leave model.init_args.num_joints out"),
    (["--model.init_args.flip_pairs", "[[1, 2]]"], "model.init_args.flip_pairs is [[1, 2]] but is linked from "
     "data.flip_pairs, which is [["),
    (["--model.init_args.bones", "[[0, 1]]"], "model.init_args.bones is [[0, 1]] but is linked from data.bones"),
    (["--model.init_args.joint_names", "[a, b]"], "model.init_args.joint_names is ['a', 'b'] but is linked from "
     "data.joint_names, which is ["),
    (["--model.init_args.schedule_epochs", "7"], "model.init_args.schedule_epochs is 7 but is linked from "
     "bootstrap.epochs_per_iteration, which is 3: leave model.init_args.schedule_epochs out"),
])
def test_a_linked_key_set_to_another_value_is_one_line_exit_2(bad, says, scene_dir, tmp_path, capsys):
    """Set by hand, a key that a link sets (the skeleton's, the schedule's) would be overridden
    silently: a different value is refused, naming the key and both values, before the detector is built."""
    rc = main(["fit", "--config", str(REPO / "conf" / "zoo_cpu.yaml"), "--data.init_args.root", str(scene_dir),
               "--bootstrap.epochs_per_iteration", "3", *bad, "--trainer.default_root_dir", str(tmp_path / "run")])
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "Seed set to" not in line]
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("mbw: error: ") and says in err[0], err[0]
    assert not (tmp_path / "run").exists()


def test_a_linked_key_set_to_its_linked_value_is_fine(scene_dir, tmp_path, monkeypatch):
    from mbw.skeleton import Skeleton

    sk = Skeleton.load(scene_dir / "skeleton.json")
    seen: dict = {}
    monkeypatch.setattr(lightning.pytorch.Trainer, "fit",
                        lambda self, model, datamodule=None, **kw: seen.update(model=model))
    pairs = "[" + ", ".join(f"[{a}, {b}]" for a, b in sk.pairs) + "]"
    assert main(["fit", "--config", str(REPO / "conf" / "zoo_cpu.yaml"), "--data.init_args.root", str(scene_dir),
                 "--trainer.default_root_dir", str(tmp_path / "run"), "--bootstrap.epochs_per_iteration", "3",
                 "--model.init_args.schedule_epochs", "3", "--model.init_args.num_joints", str(sk.num_joints),
                 "--model.init_args.flip_pairs", pairs]) == 0
    hp = seen["model"].hparams
    assert hp.num_joints == sk.num_joints and hp.schedule_epochs == 3
    assert hp.flip_pairs == [tuple(p) for p in sk.pairs] and list(hp.joint_names) == list(sk.names)
