"""CPU time of the shape prior's training, per step, on the ``mbw lift`` speed input.

The input is the one of ``benchmarks.lift_speed`` (the synthetic person, 2 views x
``--frames`` frames x 17 joints, 20 trusted frames, 30% gross outliers); the prior is fitted
in-process (:class:`mbw.prior.ShapePriorFilter`, one torch thread unless ``--prior
runtime.num_threads=N``) for ``--steps`` optimiser steps and the user CPU time of the fit
(``resource.getrusage``: the fair figure on a shared machine) is printed with the wall time and
the CPU per step. Run it at two step counts to separate the per-step cost from the fixed one
(scoring and calibration). ``--profile`` adds cProfile's top functions by own time.

Usage: ``python -m benchmarks.prior_step_time [--frames 1400] [--steps 300] [--profile]
[--prior training.batch_size=16 ...] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import resource
import time

import numpy as np

from benchmarks.corrupt import corrupt
from benchmarks.table import Report, add_json_argument
from mbw.prior import PriorConfig, ShapePriorFilter
from mbw.synth import generate_scene


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1400)
    p.add_argument("--trusted", type=int, default=20)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--profile", action="store_true", help="print cProfile's top 25 functions by own time")
    p.add_argument("--prior", nargs="*", default=[], metavar="PART.FIELD=VALUE")
    add_json_argument(p)
    args = p.parse_args(argv)
    sc = generate_scene(views=2, frames=args.frames, size=(1000, 1000), seed=0, category="human")
    trusted = np.zeros(sc.W.shape[:2], bool)
    trusted[np.linspace(0, args.frames - 1, args.trusted).round().astype(int)] = True
    c = corrupt(sc.W, "gross", 0.3, np.random.default_rng(2), protect=trusted)
    cfg = PriorConfig(seed=0).with_overrides([f"training.max_steps={args.steps}", *args.prior])
    flt = ShapePriorFilter(cfg)
    prof = cProfile.Profile() if args.profile else None
    cpu0, t0 = resource.getrusage(resource.RUSAGE_SELF).ru_utime, time.perf_counter()
    if prof is not None:
        prof.enable()
    flt.fit(c.W, trusted)
    if prof is not None:
        prof.disable()
    cpu, wall = resource.getrusage(resource.RUSAGE_SELF).ru_utime - cpu0, time.perf_counter() - t0
    steps = int(flt.history[-1]["step"]) if flt.history else args.steps
    report = Report("prior_step_time", args)
    table = report.table(["steps", "fit user CPU s", "fit wall s", "CPU ms per step (incl. fixed)", "overrides"],
                         formats={"fit user CPU s": ".2f", "fit wall s": ".2f", "CPU ms per step (incl. fixed)": ".1f"})
    table.add(steps, cpu, wall, 1000 * cpu / max(1, steps), " ".join(args.prior) or "-")
    print(table.markdown())
    report.write(args.json)
    if prof is not None:
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
