"""What the loop's later shape priors learn from: a finished run's last prior refitted on
different training sets, each scored as the last iteration's filter and for the 3D.

For each run (a finished ``mbw fit`` on a synthetic scene) the last iteration's prior is trained
again with the run's own prior settings on:

* ``loop``: what the loop trains it on (the manual labels, trusted, and the last iteration's
  swap-corrected detections as robust candidates; reproduces the run's own prior);
* ``iteration 0``: iteration 0's training set (the manual labels and their flow tracks);
* ``flow joints kept``: the detections, with iteration 0's accepted flow joints in their place;
* ``rejected dropped``: the detections without the joints the iteration before rejected.

Columns: the validation error and threshold; the average precision of each joint's residual for
the detections' wrong joints (more than 5% of the box diagonal from the truth, manual samples
left out), beside the heatmap peak's (``1 - peak``) and, for ``loop``, the leave-one-out residual
(each view's joint predicted with that joint left out of the prior's input); the share of those
joints under the threshold and their precision; PA-MPJPE of the 3D that the final labels give
(as ``mbw fit`` computes it), on every frame and on iteration 0's frames.

    python -m benchmarks.prior_training_set --run RUN ... --scene SCENE ...
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

COLUMNS = ["run", "training set", "val error", "threshold", "wrong share", "AP residual", "AP peak",
           "AP leave-one-out", "under threshold", "their precision", "PA-MPJPE all", "PA-MPJPE it0 frames", "cpu s"]


def measure(run: Path, scene: Path, table) -> None:
    from benchmarks.correction import leave_one_out
    from benchmarks.final_3d import run_prior_config
    from mbw.io.ground_truth import load_ground_truth
    from mbw.labels import LabelSet, Source
    from mbw.metrics import average_precision, pa_mpjpe
    from mbw.prior import ShapePriorFilter

    its = sorted((run / "iterations").glob("iter_*"))
    L0, prev, last = (LabelSet.load(its[i] / "labels.npz") for i in (0, -2, -1))
    with np.load(its[-1] / "candidates.npz") as z:
        W_det, peak = z["W"].astype(np.float32), z["peak"]
    n = L0.num_frames
    gt = load_ground_truth(scene / "ground_truth.npz")
    W_gt, S_gt = gt.W[:n], np.asarray(gt.S, np.float64)[:n]
    visible = gt.visible[:n] if gt.visible is not None else np.isfinite(W_gt[..., 0])
    config = run_prior_config(run)
    manual = L0.manual
    box = last.box
    diag = np.hypot(box[..., 2] - box[..., 0], box[..., 3] - box[..., 1])  # (N, V)
    err = np.linalg.norm(W_det - W_gt, axis=-1) / diag[..., None]
    ev = visible & np.isfinite(err) & ~manual[..., None]
    wrong = err > 0.05
    frames0 = np.isfinite(L0.S).all((-1, -2))
    flow_ok = (L0.source == Source.FLOW)[..., None] & L0.trusted

    def with_manual(W):
        return np.where(manual[..., None, None], L0.W, W).astype(np.float32)

    sets = {
        "loop": with_manual(W_det),
        "iteration 0": with_manual(L0.W),
        "flow joints kept": with_manual(np.where(flow_ok[..., None], L0.W, W_det)),
        "rejected dropped": with_manual(np.where(prev.trusted[..., None], W_det, np.nan)),
    }
    for name, W in sets.items():
        t = time.process_time()
        prior = ShapePriorFilter(config).fit(W, manual)
        res = np.nan_to_num(prior.score(W_det).residual, nan=9.0)
        S = np.asarray(prior.score(last.W.astype(np.float32)).S, np.float64)
        ok = np.isfinite(S).all((-1, -2))
        under = res[ev] <= prior.threshold
        row = {"run": run.name, "training set": name, "val error": prior.val_error, "threshold": prior.threshold,
               "wrong share": float(wrong[ev].mean()), "AP residual": average_precision(res[ev], wrong[ev]),
               "AP peak": average_precision(-peak[ev], wrong[ev]), "AP leave-one-out": float("nan"),
               "under threshold": float(under.mean()), "their precision": float(1 - wrong[ev][under].mean()),
               "PA-MPJPE all": pa_mpjpe(S[ok], S_gt[ok]),
               "PA-MPJPE it0 frames": pa_mpjpe(S[ok & frames0], S_gt[ok & frames0])}
        if name == "loop":
            W_loo = leave_one_out(lambda W, f=prior: f.predict(W)["W_hat"], W_det)  # (N, V, P, 2)
            loo = np.nan_to_num(np.linalg.norm(W_loo - W_det, axis=-1) / diag[..., None], nan=9.0)
            row["AP leave-one-out"] = average_precision(loo[ev], wrong[ev])
        row["cpu s"] = time.process_time() - t
        table.add(**row)


def main() -> None:
    from benchmarks.table import Report, add_json_argument

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, nargs="+", required=True)
    p.add_argument("--scene", type=Path, nargs="+", required=True, help="one scene folder per run")
    add_json_argument(p)
    args = p.parse_args()
    if len(args.run) != len(args.scene):
        p.error("give one --scene per --run")
    report = Report("prior_training_set", args)
    table = report.table(COLUMNS, stream=True, digits=3, formats={"PA-MPJPE all": ".1f", "PA-MPJPE it0 frames": ".1f",
                                                                   "cpu s": ".0f"})
    for run, scene in zip(args.run, args.scene, strict=True):
        measure(run, scene, table)
    report.write(args.json)


if __name__ == "__main__":
    main()
