"""Benchmark of the whole bootstrap pipeline (``python -m mbw fit``) on synthetic scenes.

Every row is one full ``mbw fit --config conf/demo.yaml`` run, started as a subprocess with
overrides, so each run pays its own start-up, scene generation (cached via ``MBW_CACHE``),
flow, prior, detector training and prediction. For each run the script measures the wall time
and the peak resident memory of the child (``os.wait4``'s ``ru_maxrss``) and reads the metrics
JSON of every iteration (``RUN/iterations/iter_XX/metrics.json``). Three groups:

* ``filters``: 2 views, 1.5% labels; the outlier filter is the prior (the method) or a baseline
  (``tomasi_kanade``, ``triangulation`` with the scene's true cameras, ``none``): final PCK AUC,
  PCK@0.05, accepted precision, labeled fraction, PA-MPJPE, wall time, and the PCK AUC of every
  iteration (does iteration K beat iteration 1?);
* ``views``: prior only, 2 vs 3 views and 1% vs 2% labels;
* ``scaling``: prior only, 300 / 600 / 1200 frames: wall time per stage, time per frame and
  peak memory, to check that growth is at most linear.

``--quick`` shrinks every run (iterations, detector epochs and crops per epoch, prior steps, no
report) and the grid, so the whole benchmark fits a shared 2-core CPU in well under an hour.
A failed run is kept as a row with its exit code and the last error line of its log.

Usage: ``python benchmarks/pipeline.py [--quick] [--only filters|views|scaling]
[--filters prior none] [--out-dir DIR] [--threads 1] [--timeout 1800]``. Prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbw.bootstrap.stages import FILTERS

REPO = Path(__file__).resolve().parents[1]
CB = "--bootstrap."
DATA = "--data.init_args."


@dataclass
class Spec:
    """One ``mbw fit`` run: a name (its run directory) and its scene/filter settings."""

    name: str
    views: int = 2
    frames: int = 300
    label_fraction: float = 0.015
    filter: str = "prior"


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


def quick_overrides() -> list[str]:
    """What ``--quick`` changes from conf/demo.yaml (also printed with the tables)."""
    return [
        f"{CB}iterations", "2",
        f"{CB}epochs_per_iteration", "2",
        f"{CB}prior.training.max_steps", "400",
        f"{CB}report", "false",
        f"{DATA}samples_per_epoch", "1000",
    ]


def command(spec: Spec, run_dir: Path, quick: bool) -> list[str]:
    cmd = [sys.executable, "-m", "mbw", "fit", "--config", str(REPO / "conf" / "demo.yaml"),
           "--trainer.default_root_dir", str(run_dir), "--trainer.enable_progress_bar", "false",
           f"{CB}filter", spec.filter, f"{DATA}views", str(spec.views),
           f"{DATA}frames", str(spec.frames), f"{DATA}label_fraction", str(spec.label_fraction)]
    return cmd + (quick_overrides() if quick else [])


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


def run_one(spec: Spec, out_dir: Path, quick: bool, threads: int, timeout: float) -> Result:
    """Run one ``mbw fit`` child; wall time and its own peak RSS from ``os.wait4``."""
    run_dir = out_dir / spec.name
    if (run_dir / "iterations").exists():
        raise SystemExit(f"{run_dir}: run directory exists; pass an empty --out-dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / f"{spec.name}.log"
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    env.setdefault("MBW_CACHE", str(out_dir / "scene_cache"))
    cmd = command(spec, run_dir, quick)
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


def fmt(x: Any, spec: str = "{:.3f}") -> str:
    if isinstance(x, int | float) and x == x:
        return spec.format(x)
    return "-"


def status(r: Result) -> str:
    return "ok" if r.ok else f"FAILED rc={r.rc}: {r.error}"


def table_filters(results: list[Result]) -> str:
    n_iter = max((len(r.iterations) for r in results), default=0)
    head = ["filter", "PCK AUC", "PCK@0.05", "accepted precision", "labeled fraction",
            "PA-MPJPE", "wall (s)"] + [f"AUC it{k}" for k in range(n_iter)] + ["status"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        f = r.final
        aucs = [fmt(m.get("pck_auc")) for m in r.iterations] + ["-"] * (n_iter - len(r.iterations))
        rows.append("| " + " | ".join([
            r.spec.filter, fmt(f.get("pck_auc")), fmt(f.get("pck@0.05")),
            fmt(f.get("accepted_precision")), fmt(f.get("labeled_fraction")),
            fmt(f.get("pa_mpjpe"), "{:.4f}"), fmt(r.wall_s, "{:.0f}"), *aucs, status(r)]) + " |")
    return "\n".join(rows)


def manual_frames(r: Result) -> int | str:
    """Frames with a manual label in the run's iteration-0 labeled set."""
    path = REPO / r.run_dir / "iterations" / "iter_00" / "labels.npz"
    if not path.is_file():
        return "-"
    with np.load(path, allow_pickle=False) as z:
        return int(z["manual"].any(axis=1).sum())


def table_views(results: list[Result]) -> str:
    head = ["views", "labels", "manual frames", "PCK AUC", "PCK@0.05", "accepted precision",
            "labeled fraction", "PA-MPJPE", "AUC it1 -> itK", "wall (s)", "status"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        f, s = r.final, r.spec
        it1 = r.iterations[1].get("pck_auc") if len(r.iterations) > 1 else None
        trend = f"{fmt(it1)} -> {fmt(f.get('pck_auc'))}" if it1 is not None else "-"
        rows.append("| " + " | ".join([
            str(s.views), f"{100 * s.label_fraction:g}%", str(manual_frames(r)),
            fmt(f.get("pck_auc")), fmt(f.get("pck@0.05")), fmt(f.get("accepted_precision")),
            fmt(f.get("labeled_fraction")), fmt(f.get("pa_mpjpe"), "{:.4f}"), trend,
            fmt(r.wall_s, "{:.0f}"), status(r)]) + " |")
    return "\n".join(rows)


def stage_times(r: Result) -> dict[str, float]:
    """Seconds per stage summed over iterations; the rest of the wall time is start-up, scene,
    detector training and final outputs."""
    t = {k: sum(float(m.get(f"time/{k}", 0.0)) for m in r.iterations)
         for k in ("flow", "prior", "detector_predict")}
    t["other"] = r.wall_s - sum(float(m.get("time/iteration", 0.0)) for m in r.iterations)
    return t


def table_scaling(results: list[Result]) -> str:
    head = ["frames", "samples", "flow (s)", "prior (s)", "detector predict (s)",
            "rest: start-up, scene, detector training, outputs (s)", "wall (s)",
            "wall / frame (ms)", "peak RSS (MB)", "PCK AUC", "status"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        t = stage_times(r)
        rows.append("| " + " | ".join([
            str(r.spec.frames), str(r.spec.frames * r.spec.views), fmt(t["flow"], "{:.1f}"),
            fmt(t["prior"], "{:.1f}"), fmt(t["detector_predict"], "{:.1f}"),
            fmt(t["other"], "{:.1f}"), fmt(r.wall_s, "{:.0f}"),
            fmt(1000 * r.wall_s / r.spec.frames, "{:.0f}"), fmt(r.peak_rss_mb, "{:.0f}"),
            fmt(r.final.get("pck_auc")), status(r)]) + " |")
    return "\n".join(rows)


def grid(group: str, filters: list[str]) -> list[Spec]:
    if group == "filters":
        return [Spec(f"filters_{f}", filter=f) for f in filters]
    if group == "views":
        combos = [(2, 0.01), (2, 0.02), (3, 0.01), (3, 0.02)]
        return [Spec(f"views_{v}v_{round(100 * lf)}pct", views=v, label_fraction=lf) for v, lf in combos]
    if group == "scaling":
        return [Spec(f"scaling_{n}", frames=n) for n in (300, 600, 1200)]
    raise ValueError(group)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small runs: see quick_overrides()")
    p.add_argument("--only", choices=("filters", "views", "scaling"), action="append",
                   help="run only these groups (repeatable; default all)")
    p.add_argument("--filters", nargs="+", choices=FILTERS, default=list(FILTERS),
                   help="filters compared in the filters group (default all)")
    p.add_argument("--out-dir", type=Path, default=Path("runs/bench_pipeline"),
                   help="run directories and logs go here (must not hold earlier runs)")
    p.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of each run")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per run before it is killed")
    args = p.parse_args(argv)
    groups = args.only or ["filters", "views", "scaling"]
    out_dir = args.out_dir.resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    done: dict[tuple, Result] = {}  # identical settings are run once (e.g. 2 views, 300 frames, prior)

    def run(spec: Spec) -> Result:
        key = (spec.views, spec.frames, spec.label_fraction, spec.filter)
        if key not in done:
            done[key] = run_one(spec, out_dir, args.quick, args.threads, args.timeout)
        return done[key]

    t0 = time.perf_counter()
    tables = []
    for group in groups:
        results = [run(s) for s in grid(group, args.filters)]
        render = {"filters": table_filters, "views": table_views, "scaling": table_scaling}[group]
        tables.append(f"### {group}\n\n{render(results)}\n")
        print(tables[-1], flush=True)
    print(f"total wall time {time.perf_counter() - t0:.0f} s; quick overrides: "
          f"{' '.join(quick_overrides()) if args.quick else 'none (conf/demo.yaml as is)'}; "
          f"OMP_NUM_THREADS={args.threads}", flush=True)
    ok = all(r.ok for r in done.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
