"""Whether a failed training of the shape prior shows early: train the prior's restarts on one input,
each to the end (:meth:`mbw.prior.ShapePriorFilter.fit_one`: the same held-out frames, the
initialisations of ``fit``'s restarts), and print each restart's best validation error so far at
the given steps next to its end, threshold and 3D; then, per step, the restart that the lowest
validation error so far picks and the 3D of that pick (what ``training.restart_steps`` would keep:
the kept restart trains on exactly as alone) against the pick at the end.

    python -m benchmarks.restart_ranking --run RUN --scene SCENE [--seed 0] [--restarts 6] [--at 100 200 ...]
    python -m benchmarks.restart_ranking --lift [--frames 1400] [--seed 0] [--restarts 4] [--json PATH]

``--run``: the loop's prior (the run's saved config) on a finished run's final trusted joints, 3D
as PA-MPJPE of every frame against the scene's ground truth (as ``benchmarks.prior_seeds``).
``--lift``: the default prior on ``benchmarks.lift_speed``'s input (2 views x 1400 frames, the
trusted frames only, as one round of ``mbw lift``), 3D as PA-MPJPE in % of the shape radius.
The JSON's ``data`` holds every restart's validation history.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument

DEFAULT_STEPS = (50, 100, 150, 200, 300, 400, 600, 800, 1200, 2000)


def best_so_far(history: list[dict[str, float]], step: int) -> float:
    """The lowest finite validation error of ``history`` at or before ``step`` (inf: none)."""
    vals = [h["val_error"] for h in history if h["step"] <= step and np.isfinite(h["val_error"])]
    return min(vals) if vals else float("inf")


def _run_input(run: Path, scene: Path, seed: int):
    from benchmarks.final_3d import run_prior_config
    from mbw.io.ground_truth import load_ground_truth
    from mbw.labels import LabelSet
    from mbw.metrics import pa_mpjpe

    labels = LabelSet.load(sorted((run / "iterations").glob("iter_*"))[-1] / "labels.npz")
    S_gt = np.asarray(load_ground_truth(scene / "ground_truth.npz").S, np.float64)[: labels.num_frames]
    W = np.where(labels.trusted[..., None], labels.W, np.nan).astype(np.float32)
    W_all = labels.W.astype(np.float32)

    def error_3d(S: np.ndarray) -> float:
        ok = np.isfinite(S).all((-1, -2))
        return float(pa_mpjpe(S[ok], S_gt[ok]))

    return replace(run_prior_config(run), seed=seed), W, labels.trusted.any(-1), W_all, error_3d, "PA-MPJPE"


def _lift_input(frames: int, seed: int):
    from benchmarks.lift_speed import lift_input
    from mbw.metrics import pa_mpjpe
    from mbw.prior import PriorConfig

    _, S, trusted, c = lift_input(frames)
    W = c.W.astype(np.float32)
    radius = np.mean(np.linalg.norm(S - S.mean(1, keepdims=True), axis=-1))

    def error_3d(S_pred: np.ndarray) -> float:
        return float(100 * pa_mpjpe(S_pred.astype(np.float64), S) / radius)

    return PriorConfig(seed=seed), W, trusted, W, error_3d, "PA % radius"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, help="a finished mbw fit run on a synthetic scene")
    p.add_argument("--scene", type=Path, help="its scene folder (ground truth)")
    p.add_argument("--lift", action="store_true", help="benchmarks.lift_speed's input instead of a run")
    p.add_argument("--frames", type=int, default=1400, help="with --lift")
    p.add_argument("--seed", type=int, default=0, help="the prior's seed (held-out frames, restart 0)")
    p.add_argument("--restarts", type=int, default=4)
    p.add_argument("--at", type=int, nargs="+", default=list(DEFAULT_STEPS), help="steps to compare at")
    add_json_argument(p)
    args = p.parse_args()
    if args.lift == (args.run is not None) or (args.run is not None) != (args.scene is not None):
        p.error("give --lift, or --run and --scene")

    import torch

    from mbw.prior import ShapePriorFilter

    torch.set_num_threads(1)
    cfg, W, trusted, W_all, error_3d, name = (_lift_input(args.frames, args.seed) if args.lift
                                               else _run_input(args.run, args.scene, args.seed))
    cfg = replace(cfg, training=replace(cfg.training, restarts=1))
    steps = [k for k in args.at if k < cfg.training.max_steps]
    report = Report("restart_ranking", args)
    table = report.table(["restart", *[f"val@{k}" for k in steps], "best val", "best at", "steps", "threshold",
                          name, "train s"], stream=True, digits=4, formats={"train s": ".0f", name: ".1f"})
    histories, results = [], []
    for r in range(args.restarts):
        t0 = time.process_time()
        flt = ShapePriorFilter(cfg).fit_one(W, trusted, restart=r)
        cpu = time.process_time() - t0
        h = flt.history
        err = error_3d(np.asarray(flt.score(W_all).S))
        best_at = min((x for x in h if np.isfinite(x["val_error"])), key=lambda x: x["val_error"])["step"]
        table.add(r, *[best_so_far(h, k) for k in steps], flt.val_error, best_at, h[-1]["step"] if h else 0,
                  flt.threshold, err, cpu)
        histories.append(h)
        results.append((flt.val_error, err))
    end_pick = int(np.argmin([v for v, _ in results]))
    picks = report.table(["at step", "pick", "pick by last val", "its " + name, "end pick's " + name,
                          "same as end", "worst / best val", "rank corr. with end"],
                         formats={"its " + name: ".1f", "end pick's " + name: ".1f"})
    ends = np.array([v for v, _ in results])
    for k in steps:
        vals = np.array([best_so_far(h, k) for h in histories])
        last = [([x["val_error"] for x in h if x["step"] <= k] or [np.inf])[-1] for h in histories]
        pick = int(np.argmin(vals))
        corr = (float(np.corrcoef(np.argsort(np.argsort(vals)), np.argsort(np.argsort(ends)))[0, 1])
                if len(vals) > 2 else None)
        picks.add(k, pick, int(np.argmin(last)), results[pick][1], results[end_pick][1], pick == end_pick,
                  float(vals.max() / vals.min()), corr)
    print(picks.markdown())
    report.data["histories"] = histories
    report.write(args.json)


if __name__ == "__main__":
    main()
