"""``mbw evaluate``: per-iteration accuracy of a run against ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mbw.cli import main
from mbw.labels import LabelSet


def _run_dir(tmp_path, n=10, v=2, p=5):
    rng = np.random.default_rng(0)
    W_gt = rng.uniform(0, 100, (n, v, p, 2)).astype(np.float32)
    S_gt = rng.normal(size=(n, p, 3)).astype(np.float32)
    np.savez(tmp_path / "gt.npz", W=W_gt, S=S_gt)
    manual = np.zeros((n, v), bool)
    manual[0] = True
    good = LabelSet(W=W_gt.copy(), manual=manual, accepted=np.ones((n, v), bool), S=S_gt * 2.0)
    bad_W = W_gt + 30.0
    bad_W[0] = W_gt[0]
    bad = LabelSet(W=bad_W, manual=manual, accepted=np.ones((n, v), bool))
    run = tmp_path / "run"
    bad.save(run / "iterations" / "iter_00" / "labels.npz")
    good.save(run / "iterations" / "iter_01" / "labels.npz")
    return run


def test_evaluate_reports_each_iteration(tmp_path, capsys):
    run = _run_dir(tmp_path)
    assert main(["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "gt.npz")]) == 0
    rows = json.loads((run / "evaluation.json").read_text())
    assert [r["iteration"] for r in rows] == [0, 1]
    assert rows[1]["pck_auc"] > 0.94 and rows[1]["accepted_precision"] == 1.0
    assert abs(rows[1]["pa_mpjpe"]) < 1e-4  # a scaled copy aligns exactly
    assert rows[0]["accepted_precision"] == 0.1  # only the manual frame is right
    assert len(rows[0]["pck@0.1_per_joint"]) == 5
    out = capsys.readouterr().out
    assert "| iteration |" in out


def test_evaluate_bad_inputs_exit_2(tmp_path, capsys):
    run = _run_dir(tmp_path)
    assert main(["evaluate", "--run", str(tmp_path / "nope"), "--ground-truth", str(tmp_path / "gt.npz")]) == 2
    assert "run directory not found" in capsys.readouterr().err
    np.savez(tmp_path / "other.npz", W=np.zeros((10, 2, 7, 2)))
    assert main(["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "other.npz")]) == 2
    assert "do not match the ground truth" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    assert main(["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "junk.npz")]) == 2
    assert "junk.npz" in capsys.readouterr().err
    for bad in ("0", "-0.05", "nan"):
        args = ["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "gt.npz"), "--threshold", bad]
        assert main(args) == 2
        assert "--threshold must be a fraction of the box diagonal > 0" in capsys.readouterr().err


TRUTH = {"bias": -1.0, "residual": -1.5, "peak": 5.0, "flow_bias": 0.5, "flow_residual": -2.0}


def _run_with_likelihood(tmp_path, n=400, v=2, p=6):
    """Iteration 0 from flow, iteration 1 from detections (with ``candidates.npz``): a joint is
    right (0.5% of the box diagonal off) with the probability TRUTH gives its ratio and peak, else
    20% off; the run's own likelihood is a constant 0.35."""
    from mbw.labels import Source
    from mbw.likelihood import LikelihoodModel

    rng = np.random.default_rng(1)
    truth = LikelihoodModel(**TRUTH)
    W_gt = rng.uniform(0, 100, (n, v, p, 2)).astype(np.float32)
    W_gt[..., 0, :] = 0.0
    W_gt[..., 1, :] = 100.0  # box diagonal 100 * sqrt(2)
    np.savez(tmp_path / "gt.npz", W=W_gt)
    manual = np.zeros((n, v), bool)
    manual[:4] = True
    run = tmp_path / "run"
    for k, source in enumerate((Source.FLOW, Source.DETECTOR)):
        ratio = np.exp(rng.normal(-0.5, 1.0, (n, v, p)))
        peak = rng.random((n, v, p)) if source == Source.DETECTOR else None
        right = rng.random((n, v, p)) < truth(ratio, peak)
        off = np.where(right, 0.005, 0.2) * 100 * np.sqrt(2)
        W = W_gt + off[..., None] * np.array([1.0, 0.0], np.float32)
        W[manual] = W_gt[manual]
        labels = LabelSet(W=W, manual=manual, residual=(ratio * 0.05).astype(np.float32),
                          accepted=np.ones((n, v), bool), source=np.full((n, v), source, np.int8),
                          likelihood=np.full((n, v, p), 0.35, np.float32), meta={"threshold": 0.05})
        labels.save(run / "iterations" / f"iter_{k:02d}" / "labels.npz")
        if peak is not None:
            np.savez(run / "iterations" / f"iter_{k:02d}" / "candidates.npz", peak=peak.astype(np.float32))
    return run


def test_evaluate_reports_the_likelihoods_calibration_and_refits_it_for_mbw_fit(tmp_path, capsys):
    import yaml

    run = _run_with_likelihood(tmp_path)
    fitted = tmp_path / "likelihood.yaml"
    argv = ["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "gt.npz")]
    assert main([*argv, "--fit-likelihood", str(fitted)]) == 0
    out = capsys.readouterr().out
    rows = json.loads((run / "evaluation.json").read_text())
    for row in rows:  # a constant 0.35 where most joints are right: badly calibrated
        (used,) = [r for r in row["likelihood_reliability"] if r[2]]  # mean, share right, joints
        assert used[0] == pytest.approx(0.35) and used[2] == 400 * 2 * 6 - 4 * 2 * 6  # the pseudo-labels
        assert used[1] > 0.6 and row["likelihood_ece"] == pytest.approx(used[1] - 0.35)
        assert row["likelihood_reliability"][3] == used
    assert "likelihood_ece" in out.splitlines()[0]
    assert "likelihood calibration, iteration 1 (pseudo-label joints): ECE" in out
    assert "| 0.3-0.4 | 0.350 |" in out
    doc = yaml.safe_load(fitted.read_text())
    for name, value in TRUTH.items():  # the coefficients that made the data, found again
        assert abs(doc["bootstrap"]["select"]["likelihood"][name] - value) < 0.3, name
    assert fitted.read_text().startswith("# the per-joint likelihood refitted by mbw evaluate")
    assert "parts fitted: detection, flow" in fitted.read_text()
    line = [s for s in out.splitlines() if s.startswith(f"mbw: wrote {fitted}")][0]
    ece_run, ece_fit = (float(x) for x in line.split("ECE on them ")[1].split(",")[0].split(" -> "))
    assert ece_fit < 0.05 < ece_run


def test_mbw_fit_takes_the_refitted_likelihood_as_a_second_config(tmp_path, capsys):
    from pathlib import Path

    import yaml

    run = _run_with_likelihood(tmp_path)
    fitted = tmp_path / "likelihood.yaml"
    argv = ["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "gt.npz"), "--fit-likelihood", str(fitted)]
    assert main(argv) == 0
    capsys.readouterr()
    demo = Path(__file__).resolve().parents[2] / "conf" / "demo.yaml"
    with pytest.raises(SystemExit) as done:
        main(["fit", "--config", str(demo), "--config", str(fitted), "--print_config"])
    assert done.value.code in (0, None)
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["bootstrap"]["select"]["likelihood"] == yaml.safe_load(fitted.read_text())["bootstrap"]["select"][
        "likelihood"]


def test_fit_likelihood_bad_inputs_exit_2_before_writing(tmp_path, capsys):
    run = _run_dir(tmp_path)  # no likelihood, no residuals: nothing to fit on
    argv = ["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "gt.npz")]
    assert main([*argv, "--fit-likelihood", str(tmp_path / "l.yaml")]) == 2
    err = capsys.readouterr().err
    assert "too few pseudo-label joints with a residual to fit the likelihood" in err and err.count("\n") == 1
    assert not (tmp_path / "l.yaml").exists() and not (run / "evaluation.json").exists()
    assert main([*argv, "--fit-likelihood", str(tmp_path)]) == 2
    assert "--fit-likelihood names a folder" in capsys.readouterr().err
    run = _run_with_likelihood(tmp_path / "b") if (tmp_path / "b").mkdir() is None else None
    (run / "iterations" / "iter_01" / "candidates.npz").write_bytes(b"junk")
    assert main(["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "b" / "gt.npz"),
                 "--fit-likelihood", str(tmp_path / "l.yaml")]) == 2
    assert "candidates.npz: not a readable .npz" in capsys.readouterr().err


def test_evaluate_against_3d_ground_truth_from_a_csv(tmp_path, capsys):
    from mbw.io.csv3d import write_csv3d
    from mbw.skeleton import Skeleton

    run = _run_dir(tmp_path)  # iteration 1's 3D is the truth scaled by 2; iteration 0 has none
    names = [f"j{k}" for k in range(5)]
    Skeleton(names=tuple(names), bones=((0, 1),)).save(run / "labels" / "skeleton.json")
    S_gt = np.load(tmp_path / "gt.npz")["S"]
    order = [3, 0, 4, 1, 2]  # the CSV's joints in another order
    write_csv3d(tmp_path / "gt3d.csv", S_gt[:, order], [names[k] for k in order])
    argv = ["evaluate", "--run", str(run), "--ground-truth", str(tmp_path / "gt3d.csv")]
    assert main(argv) == 0
    out = capsys.readouterr().out
    rows = json.loads((run / "evaluation.json").read_text())
    assert [r["frames_3d"] for r in rows] == [0, 10] and "pa_mpjpe" not in rows[0]
    assert abs(rows[1]["pa_mpjpe"]) < 1e-4  # a scaled copy aligns exactly, joints matched by name
    assert out.splitlines()[0] == "| iteration | labeled_fraction | frames_3d | pa_mpjpe |"
    write_csv3d(tmp_path / "shuffled.csv", S_gt, [names[k] for k in order])  # names that lie about the columns
    assert main([*argv[:-1], str(tmp_path / "shuffled.csv")]) == 0
    assert json.loads((run / "evaluation.json").read_text())[1]["pa_mpjpe"] > 0.1


def test_evaluate_3d_csv_bad_inputs_exit_2(tmp_path, capsys):
    from mbw.io.csv3d import write_csv3d

    run = _run_dir(tmp_path)
    S_gt = np.load(tmp_path / "gt.npz")["S"]
    argv = ["evaluate", "--run", str(run), "--ground-truth"]
    write_csv3d(tmp_path / "short.csv", S_gt[:4], [f"j{k}" for k in range(5)])
    assert main([*argv, str(tmp_path / "short.csv")]) == 2
    err = capsys.readouterr().err
    assert "do not match the 3D ground truth (4, 5, 3)" in err and err.count("\n") == 1
    write_csv3d(tmp_path / "gt3d.csv", S_gt, [f"j{k}" for k in range(5)])
    assert main([*argv, str(tmp_path / "gt3d.csv"), "--fit-likelihood", str(tmp_path / "l.yaml")]) == 2
    assert "--fit-likelihood needs 2D ground truth" in capsys.readouterr().err
    from mbw.skeleton import Skeleton

    Skeleton(names=("a", "b", "c", "d", "e"), bones=((0, 1),)).save(run / "labels" / "skeleton.json")
    assert main([*argv, str(tmp_path / "gt3d.csv")]) == 2
    assert "gt3d.csv: joints j0, j1, j2, j3, j4 are not the run's joints a, b, c, d, e" in capsys.readouterr().err
    (tmp_path / "junk.csv").write_text("x,y\n1,2\n")
    assert main([*argv, str(tmp_path / "junk.csv")]) == 2
    assert "junk.csv: not a 3D keypoint CSV" in capsys.readouterr().err
    assert not (run / "evaluation.json").exists()
