"""``mbw evaluate --run DIR --ground-truth FILE``: accuracy of every iteration of a run.

Reads ``RUN/iterations/iter_XX/labels.npz`` and a ground-truth ``.npz`` (``W`` (N,V,P,2), optional
``S`` (N,P,3); the synthetic scenes' ``ground_truth.npz``), prints a table and writes
``RUN/evaluation.json`` (or ``--output``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mbw.boxes import box_diagonal
from mbw.errors import InputError
from mbw.evaluation import evaluate_labels
from mbw.io.atomic import write_text_atomic
from mbw.io.ground_truth import load_ground_truth
from mbw.labels import LabelSet
from mbw.metrics import pck
from mbw.run_dir import RunDir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="a run directory written by `mbw fit`")
    parser.add_argument("--ground-truth", required=True, help="ground truth .npz with W (N,V,P,2) [and S]")
    parser.add_argument("--output", help="JSON file to write (default RUN/evaluation.json)")
    parser.add_argument("--threshold", type=float, default=0.05,
                        help="accepted-sample tolerance, fraction of the box diagonal (default 0.05)")
    parser.add_argument("--bone", metavar="JOINT,JOINT",
                        help="also normalise PCK by the true 2D length of this bone (joint names; default the "
                             "skeleton's head bone when it has one, as the paper: head-neck or nose-neck)")


def evaluate_run(run: RunDir, gt, tolerance: float = 0.05, bone: tuple[int, int] | None = None) -> list[dict]:
    """One dict of metrics per completed iteration of ``run``."""
    done = run.completed_iterations()
    if not done:
        raise InputError(run.root, "no iterations found (expected RUN/iterations/iter_XX/labels.npz)")
    rows = []
    for k in done:
        p = run.iteration_labels(k)
        labels = LabelSet.load(p)
        if labels.W.shape[1:] != gt.W.shape[1:] or len(gt.W) < labels.num_frames:
            raise InputError(p, f"labels {labels.W.shape} do not match the ground truth {gt.W.shape}")
        m = evaluate_labels(labels, gt, tolerance, bone)
        W_gt = gt.W[: labels.num_frames]
        per_joint = np.asarray(pck(labels.W, W_gt, box_diagonal(W_gt), 0.1, per_joint=True))  # (P,)
        rows.append({"iteration": k,
                     "labeled_fraction": float(labels.accepted.mean()), **m,
                     "pck@0.1_per_joint": [float(x) for x in per_joint]})
    return rows


def format_table(rows: list[dict]) -> str:
    cols = ["iteration", "labeled_fraction", "pck_auc", "pck@0.05", "pck@0.1", "pck_auc_bone", "accepted_precision",
            "joint_precision", "joint_coverage", "joint_coverage/visible", "flag_precision", "outlier_ap", "pa_mpjpe"]
    cols = [c for c in cols if any(c in r for r in rows)]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        out.append("| " + " | ".join(
            (f"{r[c]:.0f}" if c == "iteration" else f"{r[c]:.4f}") if c in r else "" for c in cols) + " |")
    return "\n".join(out)


def _bone(run: RunDir, given: str | None) -> tuple[int, int] | None:
    """The reference bone: ``--bone a,b`` by joint names (the run's skeleton), else its head bone."""
    from mbw.evaluation import reference_bone
    from mbw.skeleton import Skeleton

    path = run.skeleton
    skeleton = Skeleton.load(path) if path.is_file() else None
    if given is None:
        return reference_bone(skeleton) if skeleton is not None else None
    if skeleton is None:
        raise InputError(path, "--bone needs the run's skeleton (written by mbw fit at the end)")
    names = [n.strip() for n in given.split(",")]
    if len(names) != 2 or any(n not in skeleton.names for n in names):
        raise InputError(path, f"--bone {given!r}: give two joint names of {', '.join(skeleton.names)}")
    return skeleton.names.index(names[0]), skeleton.names.index(names[1])


def run(args: argparse.Namespace) -> int:
    run_dir = RunDir(args.run)
    if not run_dir.root.is_dir():
        raise InputError(run_dir.root, "run directory not found")
    gt = load_ground_truth(Path(args.ground_truth))
    rows = evaluate_run(run_dir, gt, args.threshold, _bone(run_dir, args.bone))
    print(format_table(rows))
    out = Path(args.output) if args.output else run_dir.evaluation
    write_text_atomic(out, json.dumps(rows, indent=1) + "\n")
    print(f"mbw: wrote {out}")
    return 0
