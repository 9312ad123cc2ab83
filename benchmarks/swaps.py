"""Left/right swaps: how often the loop's labels have them, and what the swap correction fixes.

Two tables, either or both:

* ``--synthetic``: swap scenes (:func:`mbw.synth.swaps.swap_scene`): the true 2D keypoints of
  synthetic scenes (perspective, lens distortion, 1 px noise) with limb chains (70%) or single
  left/right pairs exchanged in one view over 12 stretches of 5-30 frames;
  :func:`mbw.swaps.correct_swaps` on them. "fixed": the joints an exchange put more than 5% of the
  box diagonal off that end within 5%; "broken": the clean joints that end more than 5% off. The
  settings were chosen on scene seeds 0-2, the exchange cost on 0-7; report others. ``--set
  KEY=VALUE`` changes a :class:`mbw.swaps.SwapConfig` setting for this table.
* ``--runs RUN ...`` with ``--scene DIR`` for each: a finished run's labels (the final
  iteration's, or ``--iteration K``) against the scene's ground truth: the share of joints more
  than 5% off, the share of those that sit within 5% of their left/right twin's true position (a
  swap), how many are wrong in one view only, and the joints the run's swap correction exchanged
  (``candidates.npz``); of the iteration's raw detections, how many sit on their twin's place, how
  many of those traded places with the twin and how many share one limb with it, and what
  :func:`mbw.bootstrap.stages.correct_swaps` does to them after the fact.

    python -m benchmarks.swaps --synthetic --seeds 8 9 10 [--set exchange_cost=0.02] [--json PATH]
    python -m benchmarks.swaps --runs /work/runs/a /work/runs/b --scene $MBW_CACHE/synth-3_v2_... $MBW_CACHE/...
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument


def swap_config(settings: list[str]):
    """A :class:`mbw.swaps.SwapConfig` with ``KEY=VALUE`` settings over the defaults, each value
    parsed and checked against the field's type by jsonargparse (as ``mbw fit --bootstrap.swaps.KEY``)."""
    from jsonargparse import ArgumentParser

    from mbw.swaps import SwapConfig

    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--swaps", type=SwapConfig, default=SwapConfig())
    try:
        return parser.instantiate(parser.parse_args([f"--swaps.{item}" for item in settings])).swaps
    except Exception as exc:  # jsonargparse's ArgumentError: an unknown key or a value that does not parse
        raise SystemExit(f"--set {' '.join(settings)}: {' '.join(str(exc).split())}") from None


def synthetic_table(seeds: list[int], config=None) -> list[dict]:
    from mbw.swaps import correct_swaps
    from mbw.synth.swaps import swap_scene

    rows = []
    for category in ("quadruped", "human"):
        for views in (2, 3):
            for seed in seeds:
                sc, W, Wb, diag, wrong = swap_scene(views, seed, category)
                t = time.process_time()
                res = correct_swaps(Wb, sc.skeleton.pairs, sc.skeleton.bones, fixed=sc.manual, config=config)
                cpu = time.process_time() - t
                err = np.linalg.norm(res.W - W, axis=-1) / diag[..., None] > 0.05
                rows.append({"category": category, "views": views, "seed": seed, "swapped": int(wrong.sum()),
                             "fixed": float((wrong & ~err).sum() / max(1, wrong.sum())),
                             "broken": float((~wrong & err).sum() / (~wrong).sum()), "cpu_s": cpu})
    return rows


def run_table(runs: list[Path], scenes: list[Path], iteration: int | None) -> list[dict]:
    from mbw.boxes import box_diagonal
    from mbw.io.ground_truth import load_ground_truth
    from mbw.labels import JointState, LabelSet
    from mbw.skeleton import Skeleton

    rows = []
    for run, scene in zip(runs, scenes, strict=True):
        iters = sorted((run / "iterations").glob("iter_*"))
        d = iters[-1] if iteration is None else run / "iterations" / f"iter_{iteration:02d}"
        labels = LabelSet.load(d / "labels.npz")
        gt = load_ground_truth(scene / "ground_truth.npz")
        sk = Skeleton.load(scene / "skeleton.json")
        Wt = gt.W[: labels.num_frames]
        diag = box_diagonal(Wt)[..., None]
        perm = sk.flip_permutation()
        err = np.linalg.norm(labels.W - Wt, axis=-1) / diag
        twin = np.linalg.norm(labels.W - Wt[:, :, perm], axis=-1) / diag
        auto = ~labels.manual[..., None] & np.isfinite(err)
        wrong = auto & (err > 0.05)
        swap = wrong & (twin <= 0.05)
        one_view = wrong & (wrong.sum(1, keepdims=True) == 1)
        cands = d / "candidates.npz"
        exchanged = np.load(cands)["exchanged"] if cands.is_file() and "exchanged" in np.load(cands) else None
        trusted = np.isin(labels.joint_state, (JointState.ACCEPTED, JointState.CORRECTED)) & auto
        extra: dict = {}
        if cands.is_file():  # the swap correction on the iteration's raw detections, after the fact
            from mbw.bootstrap.stages import correct_swaps
            from mbw.swaps import SwapConfig

            c = np.load(cands)
            W_det = c["W_raw"] if "W_raw" in c else c["W"]
            e0 = np.linalg.norm(W_det - Wt, axis=-1) / diag
            t0 = np.linalg.norm(W_det - Wt[:, :, perm], axis=-1) / diag
            wd = auto & (e0 > 0.05)
            sd = wd & (t0 <= 0.05)
            pairs = np.asarray(sk.pairs).reshape(-1, 2)
            traded = sum(int((sd[:, :, x] & sd[:, :, y]).sum()) for x, y in (pairs.T, pairs.T[::-1]))
            one_limb = sum(int((sd[:, :, x] & (e0[:, :, y] <= 0.05)).sum()) for x, y in (pairs.T, pairs.T[::-1]))
            Wc, ex = correct_swaps(W_det, labels.manual, np.where(labels.manual[..., None, None], labels.W, np.nan),
                                   sk, SwapConfig())
            e1 = np.linalg.norm(Wc - Wt, axis=-1) / diag
            extra = {"det_at_twin": int(sd.sum()), "det_traded": traded, "det_both_on_one_limb": one_limb,
                     "offline_exchanged": int(ex.sum()), "offline_fixed": int((sd & (e1 <= 0.05)).sum()),
                     "offline_broken": float((auto & ~wd & (e1 > 0.05)).sum() / max(1, (auto & ~wd).sum()))}
        rows.append({
            "run": str(run), "iteration": d.name,
            "pck_auc": json.loads((d / "metrics.json").read_text()).get("pck_auc"),
            "wrong": float(wrong.sum() / auto.sum()), "swap_share": float(swap.sum() / max(1, wrong.sum())),
            "one_view_share": float(one_view.sum() / max(1, wrong.sum())),
            "trusted": float(trusted.sum() / auto.sum()),
            "trusted_wrong": float((trusted & wrong).sum() / max(1, trusted.sum())),
            "trusted_swaps": float((trusted & swap).sum() / max(1, (trusted & wrong).sum())),
            "corrected": int((labels.joint_state == JointState.CORRECTED).sum()),
            "exchanged": None if exchanged is None else int(exchanged.sum()),
            **extra,
        })
    return rows


def _print(report: Report, rows: list[dict], title: str) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))  # every row's keys, in first-seen order
    table = report.table(keys, title=title)
    for r in rows:
        table.add(**r)
    print("\n" + table.markdown())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--synthetic", action="store_true", help="the swap-scene table")
    p.add_argument("--seeds", type=int, nargs="+", default=[3, 4, 5])
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="SwapConfig settings for the swap-scene table, e.g. exchange_cost=0.02")
    p.add_argument("--runs", type=Path, nargs="*", default=[])
    p.add_argument("--scene", type=Path, nargs="*", default=[], help="one scene folder per run")
    p.add_argument("--iteration", type=int, default=None)
    add_json_argument(p)
    args = p.parse_args()
    report = Report("swaps", args)
    out: dict[str, list[dict]] = {}
    if args.synthetic:
        out["synthetic"] = synthetic_table(args.seeds, swap_config(args.set))
        _print(report, out["synthetic"], "Swap scenes: one view's chains exchanged, then mbw.swaps.correct_swaps")
        for cat in ("quadruped", "human"):
            for v in (2, 3):
                sel = [r for r in out["synthetic"] if r["category"] == cat and r["views"] == v]
                report.note(f"mean {cat} {v} views: fixed {np.mean([r['fixed'] for r in sel]):.3f}, "
                      f"broken {np.mean([r['broken'] for r in sel]):.4f}")
    if args.runs:
        out["runs"] = run_table(args.runs, args.scene, args.iteration)
        _print(report, out["runs"], "Runs: wrong joints (> 5% of the box diagonal) and swaps among them")
    report.write(args.json)


if __name__ == "__main__":
    main()
