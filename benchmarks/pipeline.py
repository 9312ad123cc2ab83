"""Benchmark of the whole bootstrap pipeline (``python -m mbw fit``) on synthetic scenes.

Every row is one full ``mbw fit --config conf/demo.yaml`` run, started as a subprocess with
overrides, so each run pays its own start-up, scene generation (cached via ``MBW_CACHE``),
flow, prior, detector training and prediction. For each run the script measures the wall time
and the peak resident memory of the child (``os.wait4``'s ``ru_maxrss``) and reads the metrics
JSON of every iteration (``RUN/iterations/iter_XX/metrics.json``). Three groups:

* ``filters``: 2 views, 1.5% labels; the outlier filter (``bootstrap.filter``, named in
  :data:`FILTERS`) is the prior (the method) or a baseline (``tomasi_kanade``, ``mvpca``,
  ``lowrank``, ``triangulation`` with the scene's true cameras, ``none``): final PCK AUC,
  PCK@0.05, accepted precision, labeled fraction, PA-MPJPE, wall time, and the PCK AUC of every
  iteration (does iteration K beat iteration 1?);
* ``views``: 2 vs 3 views and 1% vs 2% labels (``--combos``), the prior or (``--views-filters``) any
  filter;
* ``scaling``: prior only, 300 / 600 / 1200 frames: wall time per stage, time per frame and
  peak memory, to check that growth is at most linear.

``--quick`` shrinks every run (iterations, detector epochs and crops per epoch, prior steps, no
report) and the grid, so the whole benchmark fits a shared 2-core CPU in well under an hour.
A failed run is kept as a row with its exit code and the last error line of its log.

Usage: ``python -m benchmarks.pipeline [--quick] [--only filters|views|scaling]
[--filters prior none] [--scene-seeds 0 1 2] [--views-filters prior none] [--combos 3x0.015 2x0.02]
[--config conf/demo_human.yaml] [--out-dir DIR] [--threads 1] [--timeout 1800] [--json PATH] [-- MORE FIT ARGS]``.
Prints markdown tables (with several scene seeds, a mean row per filter); ``--json PATH``: their rows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from benchmarks.table import Report, Table, add_json_argument

REPO = Path(__file__).resolve().parents[1]
CB = "--bootstrap."
DATA = "--data.init_args."
#: the outlier filters compared, by short name: their ``bootstrap.filter`` class (own defaults)
FILTERS = {
    "prior": "mbw.prior.ShapePriorFilter",
    "tomasi_kanade": "mbw.filters.TomasiKanadeFilter",
    "mvpca": "mbw.filters.MultiViewPCAFilter",
    "lowrank": "mbw.filters.LowRankFilter",
    "triangulation": "mbw.filters.TriangulationFilter",
    "none": "mbw.filters.PassThroughFilter",
}


@dataclass
class Spec:
    """One ``mbw fit`` run: a name (its run directory) and its scene/filter settings."""

    name: str
    views: int | None = None  # None: the config's (conf/demo.yaml: 2 views, 300 frames, 1.5%)
    frames: int | None = None
    label_fraction: float | None = None
    filter: str = "prior"
    scene_seed: int = 0


@dataclass
class Result:
    """What one run produced: exit code, wall time, peak memory and per-iteration metrics."""

    spec: Spec
    run_dir: Path
    rc: int
    wall_s: float
    peak_rss_mb: float
    iterations: list[dict[str, Any]] = field(default_factory=list)
    error: str = ""

    @property
    def final(self) -> dict[str, Any]:
        return self.iterations[-1] if self.iterations else {}

    @property
    def ok(self) -> bool:
        return self.rc == 0 and bool(self.iterations)


def quick_overrides(filter: str = "prior") -> list[str]:
    """What ``--quick`` changes from conf/demo.yaml (also printed with the tables); the prior's
    steps only where ``filter`` is the prior."""
    prior = [f"{CB}filter.config.training.max_steps", "400"] if filter == "prior" else []
    return [
        f"{CB}iterations", "2",
        f"{CB}epochs_per_iteration", "2",
        *prior,
        f"{CB}report", "false",
        f"{DATA}samples_per_epoch", "1000",
    ]


def command(spec: Spec, run_dir: Path, quick: bool, config: Path, extra: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "mbw", "fit", "--config", str(config),
           "--trainer.default_root_dir", str(run_dir), "--trainer.enable_progress_bar", "false",
           f"{DATA}scene_seed", str(spec.scene_seed)]
    if spec.filter != "prior":  # the config's prior settings stay where the prior is compared
        cmd += [f"{CB}filter", FILTERS[spec.filter]]
    for key, value in (("views", spec.views), ("frames", spec.frames), ("label_fraction", spec.label_fraction)):
        if value is not None:
            cmd += [f"{DATA}{key}", str(value)]
    return cmd + (quick_overrides(spec.filter) if quick else []) + extra


def last_error_line(log: Path) -> str:
    """The last line of a failed run's log that looks like an error (or its last line)."""
    try:
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no log"
    for ln in reversed(lines):
        if "Error" in ln or "error:" in ln or "Exception" in ln:
            return ln[:200]
    return lines[-1][:200] if lines else "empty log"


def read_iterations(run_dir: Path) -> list[dict[str, Any]]:
    out = []
    for d in sorted((run_dir / "iterations").glob("iter_*")):
        path = d / "metrics.json"
        if path.is_file():
            m = json.loads(path.read_text())
            m["iteration"] = int(d.name.split("_")[-1])
            out.append(m)
    return out


def run_one(spec: Spec, out_dir: Path, quick: bool, threads: int, timeout: float, config: Path,
            extra: list[str]) -> Result:
    """Run one ``mbw fit`` child; wall time and its own peak RSS from ``os.wait4``."""
    run_dir = out_dir / spec.name
    if (run_dir / "iterations").exists():
        raise SystemExit(f"{run_dir}: run directory exists; pass an empty --out-dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / f"{spec.name}.log"
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    env.setdefault("MBW_CACHE", str(out_dir / "scene_cache"))
    cmd = command(spec, run_dir, quick, config, extra)
    print(f"[pipeline] {spec.name}: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=fh, stderr=subprocess.STDOUT, env=env)
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > timeout:
                proc.kill()
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.5)
    proc.returncode = os.waitstatus_to_exitcode(status)  # stop Popen from reaping it again
    wall = time.perf_counter() - t0
    rc = proc.returncode
    res = Result(spec, run_dir, rc, wall, usage.ru_maxrss / 1024.0, read_iterations(run_dir))
    if rc != 0:
        res.error = "timed out" if wall > timeout else last_error_line(log)
    print(f"[pipeline] {spec.name}: rc={rc} wall={wall:.0f}s peak={res.peak_rss_mb:.0f} MB "
          f"{res.error}", file=sys.stderr, flush=True)
    return res


def num(x: Any) -> float | int | None:
    """``x`` when it is a number (not NaN), else None (a ``-`` cell)."""
    return x if isinstance(x, int | float) and not isinstance(x, bool) and x == x else None


def status(r: Result) -> str:
    return "ok" if r.ok else f"FAILED rc={r.rc}: {r.error}"


def mean_of(results: list[Result], key: str) -> float:
    """Mean of a final metric over the runs that finished (NaN if none did)."""
    vals = [float(r.final[key]) for r in results if r.ok and r.final.get(key) is not None]
    return float(np.mean(vals)) if vals else float("nan")


def table_filters(report: Report, results: list[Result], title: str = "") -> Table:
    """One row per run, then (with several scene seeds) one mean row per filter."""
    n_iter = max((len(r.iterations) for r in results), default=0)
    head = ["filter", "scene seed", "PCK AUC", "PCK@0.05", "accepted precision", "labeled fraction",
            "PA-MPJPE", "wall (s)"] + [f"AUC it{k}" for k in range(n_iter)] + ["status"]
    table = report.table(head, title=title, formats={"PA-MPJPE": ".4f", "wall (s)": ".0f"}, empty="-")
    for r in results:
        f = r.final
        aucs = [num(m.get("pck_auc")) for m in r.iterations] + [None] * (n_iter - len(r.iterations))
        table.add(r.spec.filter, r.spec.scene_seed, num(f.get("pck_auc")), num(f.get("pck@0.05")),
                  num(f.get("accepted_precision")), num(f.get("labeled_fraction")), num(f.get("pa_mpjpe")),
                  num(r.wall_s), *aucs, status(r))
    seeds = sorted({r.spec.scene_seed for r in results})
    if len(seeds) > 1:
        for name in dict.fromkeys(r.spec.filter for r in results):
            rs = [r for r in results if r.spec.filter == name]
            n_ok = sum(r.ok for r in rs)
            table.add(f"**{name}, mean**", f"{n_ok} of {len(rs)}", num(mean_of(rs, "pck_auc")),
                      num(mean_of(rs, "pck@0.05")), num(mean_of(rs, "accepted_precision")),
                      num(mean_of(rs, "labeled_fraction")), num(mean_of(rs, "pa_mpjpe")),
                      num(float(np.mean([r.wall_s for r in rs]))), *[None] * n_iter, "")
    return table


def manual_frames(r: Result) -> int | str:
    """Frames with a manual label in the run's iteration-0 labeled set."""
    path = REPO / r.run_dir / "iterations" / "iter_00" / "labels.npz"
    if not path.is_file():
        return "-"
    with np.load(path, allow_pickle=False) as z:
        return int(z["manual"].any(axis=1).sum())


def table_views(report: Report, results: list[Result], title: str = "") -> Table:
    head = ["views", "labels", "filter", "scene seed", "manual frames", "PCK AUC", "PCK@0.05", "accepted precision",
            "labeled fraction", "PA-MPJPE", "AUC it1 -> itK", "wall (s)", "status"]
    table = report.table(head, title=title, empty="-", formats={
        "PA-MPJPE": ".4f", "wall (s)": ".0f",
        "AUC it1 -> itK": lambda v: " -> ".join("-" if x is None else f"{x:.3f}" for x in v)})
    for r in results:
        f, s = r.final, r.spec
        it1 = r.iterations[1].get("pck_auc") if len(r.iterations) > 1 else None
        trend = [num(it1), num(f.get("pck_auc"))] if it1 is not None else None
        table.add(s.views, f"{100 * s.label_fraction:g}%", s.filter, s.scene_seed, manual_frames(r),
                  num(f.get("pck_auc")), num(f.get("pck@0.05")), num(f.get("accepted_precision")),
                  num(f.get("labeled_fraction")), num(f.get("pa_mpjpe")), trend, num(r.wall_s), status(r))
    return table


def stage_times(r: Result) -> dict[str, float]:
    """Seconds per stage summed over iterations; the rest of the wall time is start-up, scene,
    detector training and final outputs."""
    t = {k: sum(float(m.get(f"time/{k}", 0.0)) for m in r.iterations)
         for k in ("flow", "prior", "detector_predict")}
    t["other"] = r.wall_s - sum(float(m.get("time/iteration", 0.0)) for m in r.iterations)
    return t


def table_scaling(report: Report, results: list[Result], title: str = "") -> Table:
    seconds = ["flow (s)", "prior (s)", "detector predict (s)", "rest: start-up, scene, detector training, outputs (s)"]
    head = ["frames", "samples", *seconds, "wall (s)", "wall / frame (ms)", "peak RSS (MB)", "PCK AUC", "status"]
    table = report.table(head, title=title, empty="-", formats={
        **dict.fromkeys(seconds, ".1f"), **dict.fromkeys(["wall (s)", "wall / frame (ms)", "peak RSS (MB)"], ".0f")})
    for r in results:
        t = stage_times(r)
        table.add(r.spec.frames, r.spec.frames * r.spec.views, num(t["flow"]), num(t["prior"]),
                  num(t["detector_predict"]), num(t["other"]), num(r.wall_s), num(1000 * r.wall_s / r.spec.frames),
                  num(r.peak_rss_mb), num(r.final.get("pck_auc")), status(r))
    return table


def grid(group: str, filters: list[str], seeds: list[int], views_filters: list[str],
         combos: list[tuple[int, float]]) -> list[Spec]:
    """The runs of one group, for every scene seed."""
    if group == "filters":
        return [Spec(f"filters_{f}_s{k}", filter=f, scene_seed=k) for k in seeds for f in filters]
    if group == "views":
        return [Spec(f"views_{v}v_{round(1000 * lf)}pm_{f}_s{k}", views=v, label_fraction=lf, filter=f, scene_seed=k)
                for k in seeds for v, lf in combos for f in views_filters]
    if group == "scaling":
        return [Spec(f"scaling_{n}", frames=n) for n in (300, 600, 1200)]
    raise ValueError(group)


def with_config_scene(spec: Spec, config: Path) -> Spec:
    """``spec`` with the views, frames and label fraction it leaves open taken from the config's
    ``data.init_args``, so that runs of the same settings are recognised as one."""
    init = (yaml.safe_load(config.read_text()) or {}).get("data", {}).get("init_args", {})
    open_fields = {k: init[k] for k in ("views", "frames", "label_fraction") if getattr(spec, k) is None and k in init}
    return replace(spec, **open_fields)


def parse_combo(text: str) -> tuple[int, float]:
    """'3x0.015' -> (3 views, 1.5% labels)."""
    v, lf = text.lower().split("x")
    return int(v), float(lf)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small runs: see quick_overrides()")
    p.add_argument("--only", choices=("filters", "views", "scaling"), action="append",
                   help="run only these groups (repeatable; default all)")
    p.add_argument("--filters", nargs="+", choices=FILTERS, default=["prior", "tomasi_kanade", "triangulation", "none"],
                   help="filters compared in the filters group (default all but mvpca and lowrank)")
    p.add_argument("--out-dir", type=Path, default=Path("runs/bench_pipeline"),
                   help="run directories and logs go here (must not hold earlier runs)")
    p.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of each run")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per run before it is killed")
    p.add_argument("--scene-seeds", type=int, nargs="+", default=[0], help="scene seeds of every group (default 0)")
    p.add_argument("--views-filters", nargs="+", choices=FILTERS, default=["prior"],
                   help="filters compared in the views group (default the prior only)")
    p.add_argument("--combos", type=parse_combo, nargs="+", default=[(2, 0.01), (2, 0.02), (3, 0.01), (3, 0.02)],
                   metavar="VIEWSxLABELS", help="the views group's settings (default 2x0.01 2x0.02 3x0.01 3x0.02)")
    p.add_argument("--config", type=Path, default=REPO / "conf" / "demo.yaml",
                   help="base config of every run (default conf/demo.yaml; conf/demo_human.yaml for the person)")
    p.add_argument("extra", nargs="*", help="more mbw fit arguments for every run (after --)")
    add_json_argument(p)
    args = p.parse_args(argv)
    report = Report("pipeline", args)
    groups = args.only or ["filters", "views", "scaling"]
    out_dir = args.out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    done: dict[tuple, Result] = {}  # identical settings are run once (e.g. 2 views, 300 frames, prior)

    def run(spec: Spec) -> Result:
        key = (spec.views, spec.frames, spec.label_fraction, spec.filter, spec.scene_seed)
        if key not in done:
            done[key] = run_one(spec, out_dir, args.quick, args.threads, args.timeout, args.config.resolve(),
                                args.extra)
        return done[key]

    t0 = time.perf_counter()
    for group in groups:
        specs = grid(group, args.filters, args.scene_seeds, args.views_filters, args.combos)
        results = [run(with_config_scene(s, args.config)) for s in specs]
        render = {"filters": table_filters, "views": table_views, "scaling": table_scaling}[group]
        print(render(report, results, title=f"### {group}").markdown() + "\n", flush=True)
        report.write(args.json)  # the groups so far
    report.note(f"total wall time {time.perf_counter() - t0:.0f} s; quick overrides: "
                f"{' '.join(quick_overrides()) if args.quick else 'none (the config as is)'}; "
                f"OMP_NUM_THREADS={args.threads}; config {args.config}; extra: {' '.join(args.extra) or 'none'}")
    report.write(args.json)
    ok = all(r.ok for r in done.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
