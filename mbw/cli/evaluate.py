"""``mbw evaluate --run DIR --ground-truth FILE``: accuracy of every iteration of a run.

Reads ``RUN/iterations/iter_XX/labels.npz`` and a ground-truth ``.npz`` (``W`` (N,V,P,2), optional
``S`` (N,P,3); the synthetic scenes' ``ground_truth.npz``), prints a table (with the calibration
of the run's per-joint likelihood: its expected calibration error per iteration and the last
iteration's reliability table) and writes ``RUN/evaluation.json`` (or ``--output``). Ground truth
in 3D only, a CSV in the layout ``mbw export --format csv3d`` writes (``frame, <joint>_x,
<joint>_y, <joint>_z, ...``, the run's joints in any order), gives each iteration's PA-MPJPE. With
``--fit-likelihood FILE.yaml`` it refits the likelihood's coefficients on the run's pseudo-label
joints against the ground truth and writes them as a config part for ``mbw fit --config``. The
work is :mod:`mbw.evaluation`'s.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mbw.errors import InputError
from mbw.evaluation import evaluate_run, evaluate_run_3d, fit_run_likelihood, likelihood_config
from mbw.io.atomic import write_text_atomic
from mbw.io.ground_truth import load_ground_truth, load_ground_truth_3d
from mbw.run_dir import RunDir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, help="a run directory written by `mbw fit`")
    parser.add_argument("--ground-truth", required=True,
                        help="ground truth .npz with W (N,V,P,2) [and S], or 3D only: a CSV frame, <joint>_x, "
                             "<joint>_y, <joint>_z, ... (as mbw export --format csv3d writes) for the PA-MPJPE")
    parser.add_argument("--output", help="JSON file to write (default RUN/evaluation.json)")
    parser.add_argument("--threshold", type=float, default=0.05,
                        help="tolerance of a right sample or joint (accepted precision, the likelihood's calibration), "
                             "fraction of the box diagonal (default 0.05)")
    parser.add_argument("--bone", metavar="JOINT,JOINT",
                        help="also normalise PCK by the true 2D length of this bone (joint names; default the "
                             "skeleton's head bone when it has one, as the paper: head-neck or nose-neck)")
    parser.add_argument("--fit-likelihood", metavar="FILE.yaml",
                        help="refit the per-joint likelihood on this run's pseudo-labels against the ground truth "
                             "(right: within --threshold) and write it as a config part: mbw fit --config RUN.yaml "
                             "--config FILE.yaml")


def format_table(rows: list[dict]) -> str:
    cols = ["iteration", "labeled_fraction", "frames_3d", "pck_auc", "pck@0.05", "pck@0.1", "pck_auc_bone",
            "accepted_precision", "joint_precision", "joint_coverage", "joint_coverage/visible", "flag_precision",
            "outlier_ap", "pa_mpjpe", "likelihood_ece"]
    cols = [c for c in cols if any(c in r for r in rows)]
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    whole = ("iteration", "frames_3d")
    for r in rows:
        out.append("| " + " | ".join(
            (f"{r[c]:.0f}" if c in whole else f"{r[c]:.4f}") if c in r else "" for c in cols) + " |")
    return "\n".join(out)


def format_reliability(row: dict) -> str:
    """The reliability table of one iteration's likelihood: per tenth, the mean likelihood, the
    share of joints right and their count."""
    out = [f"likelihood calibration, iteration {row['iteration']} (pseudo-label joints): "
           f"ECE {row['likelihood_ece']:.4f}",
           "| likelihood | mean | right | joints |", "|---|---|---|---|"]
    bins = len(row["likelihood_reliability"])
    for b, (mean, right, count) in enumerate(row["likelihood_reliability"]):
        if count:
            out.append(f"| {b / bins:.1f}-{(b + 1) / bins:.1f} | {mean:.3f} | {right:.3f} | {count} |")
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


def _run_3d(args: argparse.Namespace, run_dir: RunDir) -> int:
    """``--ground-truth`` a 3D CSV: the PA-MPJPE of every iteration's 3D."""
    from mbw.skeleton import Skeleton

    names = list(Skeleton.load(run_dir.skeleton).names) if run_dir.skeleton.is_file() else None
    rows = evaluate_run_3d(run_dir, load_ground_truth_3d(Path(args.ground_truth), names))
    print(format_table(rows))
    out = Path(args.output) if args.output else run_dir.evaluation
    write_text_atomic(out, json.dumps(rows, indent=1) + "\n")
    print(f"mbw: wrote {out}")
    return 0


def run(args: argparse.Namespace) -> int:
    if not args.threshold > 0:  # also NaN
        raise InputError(None, f"--threshold must be a fraction of the box diagonal > 0, got {args.threshold:g}")
    run_dir = RunDir(args.run)
    if not run_dir.root.is_dir():
        raise InputError(run_dir.root, "run directory not found")
    fit_to = Path(args.fit_likelihood) if args.fit_likelihood else None
    if Path(args.ground_truth).suffix.lower() == ".csv":
        if fit_to is not None:
            raise InputError(Path(args.ground_truth), "--fit-likelihood needs 2D ground truth (an .npz with W)")
        return _run_3d(args, run_dir)
    gt = load_ground_truth(Path(args.ground_truth))
    if fit_to is not None and fit_to.is_dir():
        raise InputError(fit_to, "--fit-likelihood names a folder; give a .yaml file to write")
    rows = evaluate_run(run_dir, gt, args.threshold, _bone(run_dir, args.bone))
    fitted = fit_run_likelihood(run_dir, gt, args.threshold) if fit_to is not None else None
    print(format_table(rows))
    calibrated = [r for r in rows if "likelihood_ece" in r]
    if calibrated:
        print(format_reliability(calibrated[-1]))
    out = Path(args.output) if args.output else run_dir.evaluation
    write_text_atomic(out, json.dumps(rows, indent=1) + "\n")
    print(f"mbw: wrote {out}")
    if fit_to is not None and fitted is not None:
        model, info = fitted
        write_text_atomic(fit_to, likelihood_config(model, (
            f"the per-joint likelihood refitted by mbw evaluate on {run_dir.root} against {args.ground_truth}:\n"
            f"{info['joints']} pseudo-label joints, parts fitted: {', '.join(info['parts'])}; right: within "
            f"{args.threshold:g} of the box diagonal\n"
            f"use: mbw fit --config YOUR_CONFIG.yaml --config {fit_to.name}")))
        print(f"mbw: wrote {fit_to} (likelihood fitted on {info['joints']} joints, {' and '.join(info['parts'])}; "
              f"ECE on them {info['ece_run']:.4f} -> {info['ece_fitted']:.4f}, in sample)")
    return 0
