"""The 3D users get: the loop's per-iteration 3D against a prior trained on the final trusted joints.

For each finished run on a synthetic scene: PA-MPJPE (ground-truth units: metres for the
quadruped, millimetres for the person) of every iteration's ``S`` (the loop's prior, trained on
the manual labels plus that iteration's candidates), and of ``S`` from
:func:`lift_trusted` (a prior trained on the final labels' trusted joints
alone; an accepted joint keeps its detected position, only poorly fitted ones are denoised)
with each prior profile: ``loop`` (the run's own prior settings) and ``lift`` (the ``mbw lift`` network and
schedule, :func:`mbw.lifting.lift_prior_config`), with its CPU seconds.

    python -m benchmarks.final_3d --run /work/runs/human --scene $MBW_CACHE/synth-3_human_static_v3_... \\
        [--json PATH]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.table import Report, add_json_argument


def lift_trusted(labels, config, skeleton) -> tuple[np.ndarray, float]:
    """3D per frame (N, P, 3) from a shape prior trained on the trusted joints of ``labels`` alone
    (every other joint left out of its training, no candidates), in a unit where the median bone
    length is 1, and the seconds its training took. Frames without a trusted joint get the
    prior's 3D of all their labels."""
    from mbw.metrics import median_bone_length
    from mbw.prior import ShapePriorFilter

    trusted = labels.trusted
    W = np.where(trusted[..., None], labels.W, np.nan).astype(np.float32)
    flt = ShapePriorFilter(config).fit(W, trusted.any(-1))
    res = flt.score(np.where(trusted.any((-1, -2))[:, None, None, None], W, labels.W))
    S = np.asarray(res.S, np.float64)
    unit = median_bone_length(S, skeleton.bones)
    return (S / unit if np.isfinite(unit) and unit > 0 else S).astype(np.float32), float(flt.train_seconds)


def _known(cls, values: dict) -> dict:
    """``values`` without the keys that dataclass ``cls`` no longer has (a run's saved config may
    hold options removed since), recursively."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in values:
            v, t = values[f.name], hints[f.name]
            out[f.name] = _known(t, v) if dataclasses.is_dataclass(t) and isinstance(v, dict) else v
    return out


def run_prior_config(run: Path):
    """The :class:`mbw.prior.PriorConfig` a finished run's loop used, from its saved config:
    ``bootstrap.filter.init_args.config`` (``bootstrap.prior`` in runs written before the filter's
    class_path), without options removed since."""
    import yaml
    from jsonargparse import ArgumentParser

    from mbw.prior import PriorConfig
    from mbw.run_dir import RunDir

    saved = RunDir(run).config()
    loop = yaml.safe_load(saved.read_text())["bootstrap"] if saved is not None else {}
    flt = loop.get("filter")  # a class_path and its init_args, or (runs written before) a name
    values = (flt.get("init_args") or {}).get("config") if isinstance(flt, dict) else None
    values = values or loop.get("prior") or {}
    ap = ArgumentParser()
    ap.add_argument("--prior", type=PriorConfig)
    return ap.instantiate(ap.parse_object({"prior": _known(PriorConfig, values)})).prior


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, nargs="+", required=True)
    p.add_argument("--scene", type=Path, nargs="+", required=True, help="one scene folder per run")
    p.add_argument("--profiles", nargs="*", default=["loop", "lift"], help="none: only the loop's iterations")
    p.add_argument("--seed", type=int, default=0)
    add_json_argument(p)
    args = p.parse_args()


    from mbw.io.ground_truth import load_ground_truth
    from mbw.labels import LabelSet
    from mbw.lifting import lift_prior_config
    from mbw.metrics import pa_mpjpe
    from mbw.skeleton import Skeleton

    report = Report("final_3d", args)
    table = report.table(["run", "3D from", "PA-MPJPE", "on iteration 0's frames", "train CPU s"], stream=True,
                         digits=5, formats={"train CPU s": ".0f"})
    for run, scene in zip(args.run, args.scene, strict=True):
        gt = load_ground_truth(scene / "ground_truth.npz")
        sk = Skeleton.load(scene / "skeleton.json")
        iters = sorted((run / "iterations").glob("iter_*"))
        first = None  # iteration 0 has 3D only where it has labels: its frames compare every iteration fairly
        for d in iters:
            S_it = LabelSet.load(d / "labels.npz").S.astype(np.float64)
            S_gt = np.asarray(gt.S, np.float64)[: len(S_it)]
            ok = np.isfinite(S_it).all((-1, -2))
            first = ok if first is None else first
            both = ok & first
            table.add(run.name, f"loop, {d.name}", pa_mpjpe(S_it[ok], S_gt[ok]), pa_mpjpe(S_it[both], S_gt[both]))
        labels = LabelSet.load(iters[-1] / "labels.npz")
        S_gt = np.asarray(gt.S, np.float64)[: labels.num_frames]
        for profile in args.profiles:
            if profile == "loop":
                cfg = run_prior_config(run)
            else:
                cfg = lift_prior_config(args.seed)
            t = time.process_time()
            S, _ = lift_trusted(labels, cfg, sk)
            cpu = time.process_time() - t
            ok = np.isfinite(S).all((-1, -2))
            both = ok & first
            table.add(run.name, f"final trusted joints, {profile} prior", pa_mpjpe(S[ok].astype(np.float64), S_gt[ok]),
                      pa_mpjpe(S[both].astype(np.float64), S_gt[both]), cpu)
    report.write(args.json)


if __name__ == "__main__":
    main()
