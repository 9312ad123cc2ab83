"""The shape prior's seed against its 3D: train the loop's prior on a finished run's final trusted
joints once per seed (one training each, no restarts) and print each training's best validation
error, calibrated threshold and PA-MPJPE, so that a failed training shows next to the good ones.

    python -m benchmarks.prior_seeds --run RUN --scene SCENE --seeds 0 1 2 3 [--json PATH]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="a finished mbw fit run on a synthetic scene")
    p.add_argument("--scene", type=Path, required=True, help="its scene folder (ground truth)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    add_json_argument(p)
    args = p.parse_args()

    from benchmarks.final_3d import run_prior_config
    from mbw.io.ground_truth import load_ground_truth
    from mbw.labels import LabelSet
    from mbw.metrics import pa_mpjpe
    from mbw.prior import ShapePriorFilter

    labels = LabelSet.load(sorted((args.run / "iterations").glob("iter_*"))[-1] / "labels.npz")
    S_gt = np.asarray(load_ground_truth(args.scene / "ground_truth.npz").S, np.float64)[: labels.num_frames]
    base = run_prior_config(args.run)
    trusted = labels.trusted
    W = np.where(trusted[..., None], labels.W, np.nan).astype(np.float32)
    report = Report("prior_seeds", args)
    table = report.table(["prior seed", "best validation error", "threshold", "PA-MPJPE", "train s"], stream=True,
                         digits=4, formats={"train s": ".0f"})
    for seed in args.seeds:
        cfg = replace(base, seed=seed, training=replace(base.training, restarts=1))
        prior = ShapePriorFilter(cfg).fit(W, trusted.any(-1))
        S = np.asarray(prior.score(labels.W.astype(np.float32)).S, np.float64)
        ok = np.isfinite(S).all((-1, -2))
        table.add(seed, prior.val_error, prior.threshold, pa_mpjpe(S[ok], S_gt[ok]), prior.train_seconds)
    report.write(args.json)


if __name__ == "__main__":
    main()
