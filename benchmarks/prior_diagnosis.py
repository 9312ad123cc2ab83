"""Why a trained prior's 3D is off: the decoded shapes' scale, how much they vary across frames,
the codes' magnitude and per-frame mirror flips (test-time refinement, measured with this script,
was rejected and removed: docs/benchmarks.md).

Trains :class:`~mbw.prior.ShapePriorFilter` on clean (1-2 px jitter) candidates of one set of
``benchmarks.nrsfm`` (2 views, 2% trusted) and prints, for the trained network: a table of the RMS
radius of the decoded shapes, their spread across frames (mean per-coordinate std of the
unit-free shape; near 0 = one rigid shape for every frame), the codes' spread, PA-MPJPE (% of
the shape radius), the mirror-flip rate and the full reprojection (% of the box).

Usage: ``python -m benchmarks.prior_diagnosis [--set human] [--prior PART.FIELD=VALUE ...] [--json PATH]``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from benchmarks.corrupt import corrupt
from benchmarks.nrsfm import choose_trusted, load_real, load_synth, pa_stats, reproj_error
from benchmarks.table import Report, add_json_argument
from mbw.prior import PriorConfig, ShapePriorFilter


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", default="human")
    p.add_argument("--prior", nargs="*", default=[])
    add_json_argument(p)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.set == "human":
        data = load_synth(2, 700, "human", size=(1000, 1000))
    elif args.set == "synth":
        data = load_synth(2, 700)
    else:
        data = load_real(args.set, 2, 700)
    if data is None:
        print(f"{args.set} is not available")
        return 1
    S = data["S"].astype(np.float64)
    radius = np.nanmean(np.linalg.norm(S - np.nanmean(S, 1, keepdims=True), axis=-1))
    W = corrupt(data["W"], "none", 0.0, np.random.default_rng(1)).W
    trusted = choose_trusted(W, 0.02, None)
    present = np.isfinite(W).all(-1).any(-1)
    flt = ShapePriorFilter(PriorConfig(seed=0).with_overrides(args.prior)).fit(W, trusted)
    out = flt.predict(W)
    Sn = out["S"]
    unit = Sn / np.sqrt((Sn ** 2).sum(-1).mean(-1))[:, None, None]
    st = pa_stats(Sn, S, radius, trusted.any(1))
    rep = reproj_error(out["W_hat"], data["W"], present)[0]
    report = Report("prior_diagnosis", args)
    title = f"set {args.set}, prior overrides: {' '.join(args.prior) or '(none)'}"
    table = report.table(["measure", "value"], title=title,
                         formats={"value": lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)})
    table.add("decoded shape RMS radius, median", float(np.nanmedian(np.sqrt((Sn ** 2).sum(-1).mean(-1)))))
    table.add("spread of the unit-radius shapes across frames", float(np.nanstd(unit, 0).mean()))
    table.add("code spread across frames", float(np.nanstd(out["code"], 0).mean()))
    for key in ("PA", "PA trusted", "PA other"):
        table.add(f"{key} (% of the shape radius)", round(float(st[key]), 1))
    table.add("mirror-flip rate", round(float(st["flip rate"]), 3))
    table.add("full reprojection, median (% of the box)", round(float(rep), 2))
    print(table.markdown())
    report.write(args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
