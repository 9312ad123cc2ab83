"""``mbw evaluate``: per-iteration accuracy of a run against ground truth."""

from __future__ import annotations

import json

import numpy as np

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
