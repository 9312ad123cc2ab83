"""CPU time of the shape prior's training, per step, on the ``mbw lift`` speed input.

The input is the one of ``benchmarks.lift_speed`` (the synthetic person, 2 views x
``--frames`` frames x 17 joints, 20 trusted frames, 30% gross outliers); the prior is fitted
in-process (:class:`mbw.prior.ShapePriorFilter`, one torch thread unless ``--prior
runtime.num_threads=N``) for ``--steps`` optimiser steps and the user CPU time of the fit
(``resource.getrusage``: the fair figure on a shared machine) is printed with the wall time and
the CPU per step. Run it at two step counts to separate the per-step cost from the fixed one
(scoring and calibration). ``--profile`` adds cProfile's top functions by own time.

``--loop`` times the training steps alone instead of a fit: the module's ``training_step``,
``backward`` and optimiser step (as :class:`mbw.prior.training.PriorTraining` runs them, without
validation) over the fit's own training batches, ``--steps`` of them after ``--warmup``, with
``time.process_time`` (the mean, and the best of 10 blocks); ``--torch-profile`` adds
``torch.profiler``'s ops by own CPU time.

Usage: ``python -m benchmarks.prior_step_time [--frames 1400] [--steps 300] [--profile]
[--loop [--warmup 20] [--torch-profile]] [--prior training.batch_size=16 ...] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import resource
import time

import numpy as np
import torch

from benchmarks.lift_speed import lift_input
from benchmarks.table import Report, add_json_argument
from mbw.models.nrsfm import NRSfMPrior
from mbw.prior import PriorConfig, ShapePriorFilter
from mbw.prior.data import split_frames, training_loaders


def loop_time(W: np.ndarray, trusted: np.ndarray, cfg: PriorConfig, steps: int, warmup: int,
              profile: bool) -> tuple[float, float]:
    """CPU ms per training step (``time.process_time``) of ``steps`` steps after ``warmup``, on
    the batches the fit of ``cfg`` would draw, in 10 blocks: (the mean, the best block); with
    ``profile``, print torch.profiler's table instead."""
    W = W.astype(np.float32)
    train_f, val_f = split_frames(trusted, cfg.training, cfg.seed)
    train_dl, _ = training_loaders(W, trusted, train_f, val_f, cfg.training, cfg.seed)
    batches = [b for _ in range((steps + warmup) // len(train_dl) + 1) for b in train_dl][: steps + warmup]
    torch.manual_seed(cfg.seed)
    module = NRSfMPrior(W.shape[2], cfg.model, cfg.training).train()
    opt, _ = module.optimizer_and_schedule()
    torch.set_num_threads(cfg.runtime.num_threads or torch.get_num_threads())

    def run(part: list[dict[str, torch.Tensor]], first: int) -> None:
        for i, batch in enumerate(part, first):
            module.steps_done = i
            opt.zero_grad(set_to_none=True)
            loss = module.training_step(batch, i)
            loss.backward()
            opt.step()

    run(batches[:warmup], 0)
    if profile:
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            run(batches[warmup:], warmup)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=30))
        return float("nan"), float("nan")
    blocks = np.array_split(np.arange(warmup, warmup + steps), min(10, max(1, steps)))
    ms = []
    for idx in blocks:  # the best block is the figure least disturbed by other jobs on a shared machine
        cpu0 = time.process_time()
        run(batches[idx[0] : idx[-1] + 1], int(idx[0]))
        ms.append(1000 * (time.process_time() - cpu0) / len(idx))
    return float(np.mean(ms)), float(np.min(ms))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1400)
    p.add_argument("--trusted", type=int, default=20)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--profile", action="store_true", help="print cProfile's top 25 functions by own time")
    p.add_argument("--loop", action="store_true", help="time the training steps alone (no fit)")
    p.add_argument("--warmup", type=int, default=20, help="untimed steps before the timed ones (--loop)")
    p.add_argument("--torch-profile", action="store_true", help="print torch.profiler's ops (--loop)")
    p.add_argument("--prior", nargs="*", default=[], metavar="PART.FIELD=VALUE")
    add_json_argument(p)
    args = p.parse_args(argv)
    _, _, trusted, c = lift_input(args.frames, args.trusted)  # the input of benchmarks.lift_speed
    cfg = PriorConfig(seed=0).with_overrides([f"training.max_steps={args.steps}", *args.prior])
    if args.loop:
        mean, best = loop_time(c.W, trusted, cfg, args.steps, args.warmup, args.torch_profile)
        report = Report("prior_step_time", args)
        table = report.table(["steps", "CPU ms per step", "best block", "batch", "overrides"],
                             formats={"CPU ms per step": ".2f", "best block": ".2f"})
        table.add(args.steps, mean, best, cfg.training.batch_size, " ".join(args.prior) or "-")
        print(table.markdown())
        report.write(args.json)
        return 0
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
