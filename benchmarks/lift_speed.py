"""Wall time of ``mbw lift`` on 2 views x 1400 frames x 17 joints (the issue's speed target: 60 s
on the 2-core CPU), and what it returns on that input.

The input is the synthetic person (:mod:`mbw.synth`, 1000x1000, static cameras with lens
distortion) with 20 trusted frames (evenly spaced, 1-2 px jitter) and 30% of the other samples
corrupted (``benchmarks/corrupt.py``, gross regime), written as MBW-Zoo annotations. ``mbw lift``
runs as a subprocess (train + score + write), timed wall-clock. Reported besides the time: the
outlier AP of its ``uncertainty``, the precision of the accepted samples and the share of clean
samples accepted, the PA-MPJPE of ``S_Pred`` (% of the shape radius; over every frame, and over the
frames whose every view is trusted or accepted) and the median error of
``W_Reprojected`` on accepted clean samples (% of the box diagonal).

Usage: ``python -m benchmarks.lift_speed [--frames 1400] [--threads 2] [--json PATH] [-- EXTRA LIFT ARGS]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.corrupt import corrupt
from benchmarks.table import Report, add_json_argument
from mbw.boxes import box_diagonal
from mbw.io.zoo import make_frames, read_view, save_zoo
from mbw.metrics import average_precision, pa_mpjpe
from mbw.synth import generate_scene

ROOT = Path(__file__).resolve().parents[1]


def lift_input(frames: int = 1400, n_trusted: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
    """The benchmark's input: the person's 2D ``W`` (N, 2, 17, 2) and 3D ``S`` (N, 17, 3, float64),
    the ``trusted`` (N, 2) frames (evenly spaced) and the corruption (``benchmarks.corrupt``: its
    ``W`` is what ``mbw lift`` reads, ``outlier`` the corrupted samples)."""
    sc = generate_scene(views=2, frames=frames, size=(1000, 1000), seed=0, category="human")
    W, S = sc.W, sc.S.astype(np.float64)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[np.linspace(0, frames - 1, n_trusted).round().astype(int)] = True
    return W, S, trusted, corrupt(W, "gross", 0.3, np.random.default_rng(2), protect=trusted)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1400)
    p.add_argument("--trusted", type=int, default=20)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("extra", nargs="*", help="extra arguments for mbw lift (after --)")
    add_json_argument(p)
    args = p.parse_args(argv)
    W, S, trusted, c = lift_input(args.frames, args.trusted)
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "in", Path(tmp) / "out"
        W_gt = np.where(trusted[:, :, None, None], c.W, np.nan)
        save_zoo(src, ["CAM_1", "CAM_2"], make_frames(W_gt, W_pred=c.W))
        env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "PYTHONPATH": str(ROOT)}
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "mbw", "lift", "--input", str(src), "--output", str(out),
                            *args.extra], env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            print(r.stderr, file=sys.stderr)
            return r.returncode
        views = [read_view(out / f"CAM_{k}.pkl") for k in (1, 2)]
    unc = np.array([[f["uncertainty"] for f in v] for v in views]).T  # (N, V)
    conf = np.array([[f["confidence"] for f in v] for v in views]).T
    S_pred = np.stack([np.asarray(f["S_Pred"]) for f in views[0]])
    W_rep = np.stack([np.stack([np.asarray(f["W_Reprojected"]) for f in v]) for v in views], 1)
    ev = ~trusted
    clean = ev & ~c.outlier
    radius = np.mean(np.linalg.norm(S - S.mean(1, keepdims=True), axis=-1))
    err = np.linalg.norm(W_rep - W, axis=-1) / box_diagonal(W)[..., None]
    print(r.stdout.strip())
    report = Report("lift_speed", args)
    table = report.table(
        ["frames", "wall s", "AP", "acc precision", "clean accepted", "PA % radius", "PA % radius, confident frames",
         "reproj acc clean med %"],
        formats={"wall s": ".1f", "PA % radius": ".1f", "PA % radius, confident frames": ".1f",
                 "reproj acc clean med %": ".2f"})
    sure = conf.all(1)  # frames whose every view is trusted or accepted: the 3D a user keeps
    table.add(args.frames, wall, average_precision(np.nan_to_num(unc[ev], nan=1e6), c.outlier[ev]),
              (~c.outlier[conf & ev]).mean(), conf[clean].mean(), 100 * pa_mpjpe(S_pred, S) / radius,
              100 * pa_mpjpe(S_pred[sure], S[sure]) / radius, 100 * np.median(err[conf & clean]))
    print(table.markdown())
    report.write(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
