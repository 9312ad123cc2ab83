"""Bad input to every command, run as real ``python -m mbw`` subprocesses.

Every case must end with exit code 2, a last stderr line ``mbw: error: <file>: <problem>``
naming the file and the problem, no traceback, its input folders bit-identical before and
after (hashed), and no output left behind. The cases are built from damaged copies of the
tiny synthetic scene, then all run two at a time by one module fixture (interpreter start-up
dominates), and each case is checked by its own test.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from mbw.codecs.heatmaps import HeatmapCodec
from mbw.io.dlc import write_dlc_csv
from mbw.io.zoo import read_view, write_view
from mbw.labels import LabelSet
from mbw.models.detector import KeypointDetector
from mbw.skeleton import Skeleton

pytestmark = pytest.mark.slow  # whole commands in subprocesses: minutes

REPO = Path(__file__).resolve().parents[2]


@dataclass
class Case:
    """One bad-input run: arguments, the folders it must not touch, where output would go,
    and the words the last stderr line must contain (besides the file)."""

    argv: list[str]
    inputs: list[Path]
    output: Path | None
    names: str | None  # the file or folder the message must name (None: a pure option error)
    words: list[str]
    marker: Path | None = None  # side effect of a hostile payload: must not exist afterwards
    partial_ok: bool = False  # the command may leave an (empty) output folder
    before: dict[str, dict[str, str]] = field(default_factory=dict)


class _Payload:
    """Pickles as a call to ``os.mkdir(marker)``: if it ever runs, the marker folder appears."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.mkdir, (self.marker,))


# -- damaging copies of the scene ------------------------------------------------------------------


def _copy(src: Path, dst: Path) -> Path:
    return Path(shutil.copytree(src, dst))


def _edit_view(path: Path, fn: Callable[[list[dict]], list[dict]]) -> None:
    write_view(path, fn(read_view(path)))


def _manual_index(frames: list[dict]) -> int:
    return next(i for i, f in enumerate(frames) if np.isfinite(f["W_GT"]).any())


def _videos(scene: Path, dst: Path, truncate: str | None = None) -> Path:
    """A copy of ``scene`` with ``images/CAM_k.mp4`` videos instead of image folders; the
    video of view ``truncate`` is cut to 40% of its bytes."""
    out = _copy(scene, dst)
    for cam in ("CAM_1", "CAM_2"):
        files = sorted((out / "images" / cam).glob("*.jpg"))
        first = cv2.imread(str(files[0]))
        h, w = first.shape[:2]
        path = out / "images" / f"{cam}.mp4"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
        for f in files:
            writer.write(cv2.imread(str(f)))
        writer.release()
        shutil.rmtree(out / "images" / cam)
        if cam == truncate:
            data = path.read_bytes()
            path.write_bytes(data[: int(0.4 * len(data))])
    return out


def _ckpt(path: Path, skeleton: Skeleton, payload: Path | None = None) -> Path:
    torch.manual_seed(0)
    model = KeypointDetector.from_skeleton(skeleton, backbone="hrnet_tiny_w8", codec=HeatmapCodec(32, 8))
    ckpt: dict = {"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}
    if payload is not None:
        ckpt["callbacks"] = _Payload(payload)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, path)
    return path


def build_cases(tmp: Path, scene: Path, lift_in: Path) -> dict[str, Case]:
    """Every bad-input case, its damaged inputs written under ``tmp``."""
    cases: dict[str, Case] = {}
    out = tmp / "outputs"

    def add(name: str, argv: list[str], inputs: list[Path], names: Path | str | None, *words: str,
            output: Path | None = None, **kw) -> None:
        cases[name] = Case([str(a) for a in argv], inputs, output, None if names is None else str(names),
                           list(words), **kw)

    # ---- track: MBW-Zoo folder with images/ and annot/ -----------------------------------------
    def track(name: str, src: Path, names: Path | str, *words: str, **kw) -> None:
        o = out / name
        add(name, ["track", "--input", src, "--output", o, "--no-progress"], [src], names, *words,
            output=o, **kw)

    d = _copy(scene, tmp / "t_missing_view")
    shutil.rmtree(d / "images" / "CAM_2")
    track("track_missing_view", d, d / "images" / "CAM_2", "not found")

    d = _copy(scene, tmp / "t_extra_view_annot")
    shutil.copy(d / "annot" / "CAM_2.pkl", d / "annot" / "CAM_3.pkl")
    track("track_extra_view_annot", d, d / "images" / "CAM_3", "not found")

    d = _copy(scene, tmp / "t_extra_view_images")
    shutil.copytree(d / "images" / "CAM_2", d / "images" / "CAM_3")
    track("track_extra_view_images", d, "CAM_3", "annot")

    # views of different lengths are tracked each on its own (before mbw sync), but a manual label
    # on a frame beyond its view's end is refused
    d = _copy(scene, tmp / "t_frames_images")
    last = max(i for i, f in enumerate(read_view(d / "annot" / "CAM_2.pkl")) if np.isfinite(f["W_GT"]).any())
    for img in sorted((d / "images" / "CAM_2").glob("*.jpg"))[last:]:
        img.unlink()
    track("track_frame_count_images", d, d / "annot", "is labeled but the video has only")

    d = _copy(scene, tmp / "t_frames_annot")
    _edit_view(d / "annot" / "CAM_2.pkl", lambda fr: fr[:-3])
    track("track_frame_count_annot", d, d / "annot" / "CAM_2.pkl", "different frame counts")

    d = _copy(scene, tmp / "t_corrupt_image")
    bad = sorted((d / "images" / "CAM_1").glob("*.jpg"))[12]
    bad.write_bytes(b"\xff\xd8\xff\xe0 this is not a JPEG any more" + bytes(200))
    track("track_corrupt_image_mid", d, bad, "unreadable image")

    d = _videos(scene, tmp / "t_truncated_video", truncate="CAM_1")
    track("track_truncated_video", d, d / "images" / "CAM_1.mp4", "video")

    d = _copy(scene, tmp / "t_joints")
    _edit_view(d / "annot" / "CAM_2.pkl", lambda fr: [{**f, "W_GT": f["W_GT"][:-1]} for f in fr])
    track("track_joint_count", d, d / "annot" / "CAM_2.pkl", "joints")

    d = _copy(scene, tmp / "t_nan_only")
    for cam in ("CAM_1", "CAM_2"):
        _edit_view(d / "annot" / f"{cam}.pkl",
                   lambda fr: [{**f, "W_GT": np.full_like(f["W_GT"], np.nan)} for f in fr])
    track("track_nan_only_labels", d, d / "annot", "no manual labels")

    d = _copy(scene, tmp / "t_nan_view")
    _edit_view(d / "annot" / "CAM_2.pkl",
               lambda fr: [{**f, "W_GT": np.full_like(f["W_GT"], np.nan)} for f in fr])
    track("track_view_without_labels", d, d / "annot", "CAM_2", "no manual labels")

    def outside(fr: list[dict]) -> list[dict]:
        i = _manual_index(fr)
        fr[i]["W_GT"] = fr[i]["W_GT"].copy()
        fr[i]["W_GT"][2] = (500.0, -300.0)
        return fr

    d = _copy(scene, tmp / "t_outside")
    _edit_view(d / "annot" / "CAM_1.pkl", outside)
    track("track_label_outside_image", d, d / "annot", "outside")

    d = _copy(scene, tmp / "t_unknown_format")
    (d / "annot" / "CAM_1.pkl").write_text(json.dumps({"W_GT": [[1, 2]]}))
    track("track_label_unknown_format", d, d / "annot" / "CAM_1.pkl", "pickle")

    d = _copy(scene, tmp / "t_unsafe")
    marker = tmp / "PWNED_track"
    (d / "annot" / "CAM_1.pkl").write_bytes(pickle.dumps([{"W_GT": _Payload(marker)}], protocol=4))
    track("track_unsafe_pickle", d, d / "annot" / "CAM_1.pkl", "refusing", marker=marker)

    track("track_missing_input", tmp / "no_such_scene", tmp / "no_such_scene", "not found")

    # ---- lift: MBW-Zoo annotation folder with W_Predictions --------------------------------------
    def lift(name: str, src: Path, names: Path | str, *words: str, extra: list | None = None,
             **kw) -> None:
        o = out / name
        add(name, ["lift", "--input", src, "--output", o, "--max-steps", "20", *(extra or [])],
            [src], names, *words, output=o, **kw)

    d = _copy(lift_in, tmp / "l_joints")
    _edit_view(d / "CAM_2.pkl", lambda fr: [{**f, "W_GT": f["W_GT"][:-1],
                                             "W_Predictions": f["W_Predictions"][:-1]} for f in fr])
    lift("lift_joint_count", d, d / "CAM_2.pkl", "joints")

    d = _copy(lift_in, tmp / "l_frames")
    _edit_view(d / "CAM_1.pkl", lambda fr: fr[:-1])
    lift("lift_frame_count", d, d, "different frame counts", "CAM_1: 23")

    d = _copy(lift_in, tmp / "l_nan_view")
    _edit_view(d / "CAM_2.pkl", lambda fr: [{k: (np.full_like(v, np.nan) if k.startswith("W_") else v)
                                             for k, v in f.items()} for f in fr])
    lift("lift_all_nan_view", d, d / "CAM_2.pkl", "NaN")

    d = _copy(lift_in, tmp / "l_few_trusted")
    for cam in ("CAM_1", "CAM_2"):
        _edit_view(d / f"{cam}.pkl", lambda fr: [
            {**f, "W_GT": f["W_GT"] if i in (0, 4) else np.full_like(f["W_GT"], np.nan)}
            for i, f in enumerate(fr)])
    lift("lift_too_few_trusted", d, d, "trusted", "at least")

    d = _copy(scene / "annot", tmp / "l_no_candidates")
    lift("lift_no_candidates", d, d, "W_Predictions")

    d = _copy(lift_in, tmp / "l_unsafe")
    marker = tmp / "PWNED_lift"
    (d / "CAM_2.pkl").write_bytes(pickle.dumps([{"W_GT": _Payload(marker)}], protocol=2))
    lift("lift_unsafe_pickle", d, d / "CAM_2.pkl", "refusing", marker=marker)

    d = _copy(lift_in, tmp / "l_missing_view")
    (d / "CAM_2.pkl").unlink()
    (d / "CAM_1.pkl").unlink()
    lift("lift_missing_views", d, d, "no CAM_<k>.pkl")

    # unknown label format through --dlc: a COCO-looking JSON and a truncated CSV
    d = tmp / "l_dlc"
    d.mkdir()
    (d / "cam1.csv").write_text(json.dumps({"images": [], "annotations": []}))
    (d / "trusted.txt").write_text("0 4 8")
    o = out / "lift_dlc_unknown_format"
    add("lift_dlc_unknown_format", ["lift", "--dlc", d / "cam1.csv", d / "cam1.csv", "--trusted-frames",
        d / "trusted.txt", "--output", o], [d], d / "cam1.csv", "DeepLabCut", output=o)
    W = np.random.default_rng(0).uniform(0, 90, (24, 5, 2))
    write_dlc_csv(d / "a.csv", W, None, [f"j{k}" for k in range(5)])
    write_dlc_csv(d / "b.csv", W[:20], None, [f"j{k}" for k in range(5)])
    o = out / "lift_dlc_frame_count"
    add("lift_dlc_frame_count", ["lift", "--dlc", d / "a.csv", d / "b.csv", "--trusted-frames",
        d / "trusted.txt", "--output", o], [d], d / "b.csv", "frames", output=o)
    write_dlc_csv(d / "c.csv", W[:, :4], None, [f"j{k}" for k in range(4)])
    o = out / "lift_dlc_joint_count"
    add("lift_dlc_joint_count", ["lift", "--dlc", d / "a.csv", d / "c.csv", "--trusted-frames",
        d / "trusted.txt", "--output", o], [d], d / "c.csv", "bodyparts", output=o)

    lift("lift_missing_input", tmp / "no_such_annot", tmp / "no_such_annot", "not found")

    # ---- predict ---------------------------------------------------------------------------------
    other = Skeleton(names=("head", "left", "right"), bones=((0, 1), (0, 2)), pairs=((1, 2),))
    ck = tmp / "ckpt"
    other_ckpt = _ckpt(ck / "other.ckpt", other)
    frames_dir = _copy(scene / "images" / "CAM_1", tmp / "p_frames" / "CAM_1")

    def predict(name: str, argv: list, inputs: list[Path], names: Path | str, *words: str, **kw) -> None:
        o = out / name
        add(name, ["predict", *argv, "--output", o, "--no-progress", "--device", "cpu"], inputs, names,
            *words, output=o, **kw)

    predict("predict_other_skeleton",
            ["--ckpt", other_ckpt, "--frames", frames_dir, "--skeleton", scene / "skeleton.json"],
            [ck, frames_dir.parent], other_ckpt, "skeleton")
    predict("predict_missing_ckpt", ["--ckpt", ck / "nope.ckpt", "--frames", frames_dir],
            [ck, frames_dir.parent], ck / "nope.ckpt", "not found")
    junk = ck / "junk.ckpt"
    junk.write_bytes(os.urandom(3000))
    predict("predict_corrupt_ckpt", ["--ckpt", junk, "--frames", frames_dir], [ck, frames_dir.parent],
            junk, "checkpoint")
    marker = tmp / "PWNED_ckpt"
    evil = _ckpt(ck / "evil.ckpt", other, payload=marker)
    predict("predict_unsafe_ckpt", ["--ckpt", evil, "--frames", frames_dir], [ck, frames_dir.parent],
            evil, "checkpoint", marker=marker)
    d = _copy(scene / "images" / "CAM_2", tmp / "p_corrupt" / "CAM_2")
    bad = sorted(d.glob("*.jpg"))[11]
    bad.write_bytes(bad.read_bytes()[:40])
    predict("predict_corrupt_image_mid", ["--ckpt", other_ckpt, "--frames", d], [ck, d.parent], bad,
            "unreadable image")
    v = _videos(scene, tmp / "p_video", truncate="CAM_2") / "images" / "CAM_2.mp4"
    predict("predict_truncated_video", ["--ckpt", other_ckpt, "--video", v], [ck, v.parent], v, "video")
    predict("predict_missing_frames", ["--ckpt", other_ckpt, "--frames", tmp / "no_such_frames"], [ck],
            tmp / "no_such_frames", "not found")

    # ---- evaluate --------------------------------------------------------------------------------
    gt = scene / "ground_truth.npz"
    run = tmp / "e_run"
    labels = run / "iterations" / "iter_00" / "labels.npz"
    labels.parent.mkdir(parents=True)
    LabelSet(W=np.zeros((24, 2, 5, 2), np.float32), manual=np.zeros((24, 2), bool)).save(labels)
    add("evaluate_joint_count", ["evaluate", "--run", run, "--ground-truth", gt], [run, scene], labels,
        "do not match", output=run / "evaluation.json")
    run2 = tmp / "e_run_corrupt"
    labels2 = run2 / "iterations" / "iter_00" / "labels.npz"
    labels2.parent.mkdir(parents=True)
    LabelSet(W=np.zeros((24, 2, 5, 2), np.float32), manual=np.zeros((24, 2), bool)).save(labels2)
    labels2.write_bytes(labels2.read_bytes()[:100])
    add("evaluate_truncated_labels", ["evaluate", "--run", run2, "--ground-truth", gt], [run2, scene],
        labels2, "not a readable", output=run2 / "evaluation.json")
    bad_gt = tmp / "e_gt" / "gt.npz"
    bad_gt.parent.mkdir()
    np.savez(bad_gt, S=np.zeros((3, 2, 3)))
    add("evaluate_gt_without_W", ["evaluate", "--run", run, "--ground-truth", bad_gt], [run, bad_gt.parent],
        bad_gt, "'W'", output=run / "evaluation.json")
    empty = tmp / "e_empty_run"
    empty.mkdir()
    add("evaluate_no_iterations", ["evaluate", "--run", empty, "--ground-truth", gt], [empty, scene], empty,
        "no iterations", output=empty / "evaluation.json")
    add("evaluate_missing_run", ["evaluate", "--run", tmp / "no_run", "--ground-truth", gt], [scene],
        tmp / "no_run", "not found")

    # ---- synth -----------------------------------------------------------------------------------
    d = tmp / "s_user_folder"
    d.mkdir()
    (d / "precious.txt").write_text("do not delete")
    add("synth_nonempty_out", ["synth", "--out", d, "--frames", "4", "--size", "32x24"], [d], d, "not empty")
    f = tmp / "s_file"
    f.write_text("a file")
    add("synth_out_is_file", ["synth", "--out", f, "--frames", "4", "--size", "32x24"], [tmp / "s_user_folder"],
        f, "not a folder")
    o = out / "synth_bad_size"
    add("synth_bad_size", ["synth", "--out", o, "--size", "96by72"], [], None, "--size", "WIDTHxHEIGHT",
        output=o)

    # ---- fit (LightningCLI) ----------------------------------------------------------------------
    cfg = tmp / "f_cfg"
    cfg.mkdir()
    (cfg / "unknown_key.yaml").write_text("trainer:\n  bogus_key: 1\n")
    (cfg / "wrong_type.yaml").write_text("trainer:\n  max_epochs: lots\n")
    for name, yaml in (("fit_unknown_key", "unknown_key.yaml"), ("fit_wrong_type", "wrong_type.yaml")):
        o = out / name
        add(name, ["fit", "--config", REPO / "conf" / "demo.yaml", "--config", cfg / yaml,
                   "--trainer.default_root_dir", o], [cfg, REPO / "conf"], cfg / yaml,
            "bogus_key" if "unknown" in name else "max_epochs", output=o)
    o = out / "fit_missing_data"
    add("fit_missing_data", ["fit", "--config", REPO / "conf" / "zoo_cpu.yaml", "--data.init_args.root",
        tmp / "no_such_data", "--trainer.default_root_dir", o], [REPO / "conf"], tmp / "no_such_data",
        "not found", output=o)
    o = out / "fit_too_few_manual_frames"  # the tiny scene has 2 manual frames; the prior needs 3
    add("fit_too_few_manual_frames", ["fit", "--config", REPO / "conf" / "zoo_cpu.yaml", "--data.init_args.root",
        scene, "--trainer.default_root_dir", o, "--trainer.enable_progress_bar", "false"], [scene, REPO / "conf"],
        scene / "annot", "at least 3", output=o)

    # --resume on a run directory whose last.ckpt is truncated or hostile
    rich = _copy(scene, tmp / "f_scene_4_manual")
    W = np.load(scene / "ground_truth.npz")["W"]  # (N, V, P, 2)
    for v, cam in enumerate(("CAM_1", "CAM_2")):
        def more(fr: list[dict], v: int = v) -> list[dict]:
            for i in (7, 19):
                w = W[i, v].astype(np.float64)
                inside = ((w >= 0) & (w <= (95, 71))).all(-1)
                fr[i] = {**fr[i], "W_GT": np.where(inside[:, None], w, np.nan)}
            return fr
        _edit_view(rich / "annot" / f"{cam}.pkl", more)
    tiny = ["--bootstrap.iterations", "1", "--bootstrap.epochs_per_iteration",
            "1", "--bootstrap.filter.config.training.max_steps", "20", "--trainer.limit_train_batches", "1",
            "--trainer.limit_val_batches", "1", "--trainer.enable_progress_bar", "false"]
    for name in ("fit_resume_truncated_checkpoint", "fit_resume_unsafe_checkpoint"):
        run = tmp / name
        last = run / "checkpoints" / "last.ckpt"
        marker = tmp / f"PWNED_{name}"
        _ckpt(last, other, payload=marker if "unsafe" in name else None)
        if "truncated" in name:
            last.write_bytes(last.read_bytes()[:5000])
        add(name, ["fit", "--config", REPO / "conf" / "zoo_cpu.yaml", "--data.init_args.root", rich,
                   "--trainer.default_root_dir", run, *tiny, "--resume"], [rich, run / "checkpoints"], last,
            "checkpoint", marker=marker, partial_ok=True)
    return cases


@pytest.fixture(scope="module")
def results(tmp_path_factory, scene_dir, lift_dir, mbw) -> dict[str, tuple[Case, object, dict]]:
    """Build every case, hash its inputs, run them all (2 at a time) and hash again."""
    tmp = tmp_path_factory.mktemp("bad")
    cases = build_cases(tmp, scene_dir, lift_dir)
    for c in cases.values():
        c.before = {str(p): mbw.tree_hash(p) for p in c.inputs if p.exists()}
    done = mbw.run_preloaded([c.argv for c in cases.values()], workers=2)
    out = {}
    for (name, c), r in zip(cases.items(), done, strict=True):
        after = {str(p): mbw.tree_hash(p) for p in c.inputs if p.exists()}
        out[name] = (c, r, after)
    return out


CASE_NAMES = [
    "track_missing_view", "track_extra_view_annot", "track_extra_view_images", "track_frame_count_images",
    "track_frame_count_annot", "track_corrupt_image_mid", "track_truncated_video", "track_joint_count",
    "track_nan_only_labels", "track_view_without_labels", "track_label_outside_image",
    "track_label_unknown_format", "track_unsafe_pickle", "track_missing_input",
    "lift_joint_count", "lift_frame_count", "lift_all_nan_view", "lift_too_few_trusted",
    "lift_no_candidates", "lift_unsafe_pickle", "lift_missing_views", "lift_dlc_unknown_format",
    "lift_dlc_frame_count", "lift_dlc_joint_count", "lift_missing_input",
    "predict_other_skeleton", "predict_missing_ckpt", "predict_corrupt_ckpt", "predict_unsafe_ckpt",
    "predict_corrupt_image_mid", "predict_truncated_video", "predict_missing_frames",
    "evaluate_joint_count", "evaluate_truncated_labels", "evaluate_gt_without_W", "evaluate_no_iterations",
    "evaluate_missing_run",
    "synth_nonempty_out", "synth_out_is_file", "synth_bad_size",
    "fit_unknown_key", "fit_wrong_type", "fit_missing_data", "fit_too_few_manual_frames",
    "fit_resume_truncated_checkpoint", "fit_resume_unsafe_checkpoint",
]


def test_every_case_is_listed(tmp_path, scene_dir, lift_dir) -> None:
    assert sorted(build_cases(tmp_path, scene_dir, lift_dir)) == sorted(CASE_NAMES)


#: Known open bugs (reported): LightningCLI's own parser errors print a usage dump whose last
#: line names the key but not the config file; too few manual frames for the prior is caught
#: in iteration 0 with no file named, after the logger has created ``lightning_logs/``.
OPEN: dict[str, str] = {}


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=f"open bug: {OPEN[n]}")) if n in OPEN else n
     for n in CASE_NAMES],
)
def test_bad_input(name: str, results) -> None:
    case, r, after = results[name]
    detail = f"\n$ mbw {' '.join(case.argv)}\nrc={r.rc}\nstderr:\n{r.stderr[-3000:]}"
    assert "Traceback" not in r.stderr, detail
    assert r.rc == 2, detail
    last = r.last_line
    if case.names is not None:
        assert case.names in last, f"last line does not name {case.names}" + detail
    for w in case.words:
        assert w in last, f"last line lacks {w!r}" + detail
    assert "error:" in last, detail
    assert after == case.before, "an input folder was modified" + detail
    if case.marker is not None:
        assert not case.marker.exists(), "the hostile payload ran" + detail
    if case.output is not None and not case.partial_ok:
        assert not case.output.exists() or not any(case.output.rglob("*")), \
            f"partial output left in {case.output}: {sorted(map(str, case.output.rglob('*')))}" + detail


#: Cases also run through a plain ``python -m mbw`` subprocess: the preloaded runner must
#: behave exactly like the real entry point (same exit code, same last stderr line).
REAL_SUBPROCESS = ["track_unsafe_pickle", "lift_joint_count", "predict_other_skeleton", "fit_missing_data"]


@pytest.mark.parametrize("name", REAL_SUBPROCESS)
def test_real_entry_point_agrees(name: str, results, mbw) -> None:
    case, r, _ = results[name]
    if case.output is not None and case.output.exists():
        shutil.rmtree(case.output)
    real = mbw.run(case.argv)
    assert "Traceback" not in real.stderr, real.stderr[-3000:]
    assert (real.rc, real.last_line) == (r.rc, r.last_line)
    if case.marker is not None:
        assert not case.marker.exists()


def test_no_hostile_payload_ran(results) -> None:
    """Whatever else a case got wrong (open bugs included), no payload may ever have run."""
    markers = [c.marker for c, _, _ in results.values() if c.marker is not None]
    assert len(markers) == 5
    assert [m for m in markers if m.exists()] == []
