"""Why a trained prior's 3D is off: the decoded shapes' scale, how much they vary across frames,
the codes' magnitude and per-frame mirror flips (test-time refinement, measured with this script,
was rejected and removed: docs/benchmarks.md).

Trains :class:`~mbw.prior.ShapePriorFilter` on clean (1-2 px jitter) candidates of one set of
``benchmarks/nrsfm.py`` (2 views, 2% trusted) and prints, for the trained network: the RMS
radius of the decoded shapes, their spread across frames (mean per-coordinate std of the
unit-free shape; near 0 = one rigid shape for every frame), the codes' spread, PA-MPJPE (% of
the shape radius), the mirror-flip rate and the full reprojection (% of the box).

Usage: ``python benchmarks/prior_diagnosis.py [--set human] [--prior PART.FIELD=VALUE ...]``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from mbw.prior import PriorConfig, ShapePriorFilter

try:
    from corrupt import corrupt
    from nrsfm import choose_trusted, load_real, load_synth, pa_stats, reproj_error
except ImportError:
    from benchmarks.corrupt import corrupt
    from benchmarks.nrsfm import choose_trusted, load_real, load_synth, pa_stats, reproj_error


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--set", default="human")
    p.add_argument("--prior", nargs="*", default=[])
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
    print(f"set {args.set}, prior overrides: {' '.join(args.prior) or '(none)'}")
    print(f"decoded shape RMS radius: median {np.nanmedian(np.sqrt((Sn ** 2).sum(-1).mean(-1))):.3g}")
    print(f"spread of the unit-radius shapes across frames: {np.nanstd(unit, 0).mean():.3g}")
    print(f"code spread across frames: {np.nanstd(out['code'], 0).mean():.3g}")
    st = pa_stats(Sn, S, radius, trusted.any(1))
    rep = reproj_error(out["W_hat"], data["W"], present)[0]
    print(f"PA {st['PA']:.1f}% (trusted {st['PA trusted']:.1f}%, other {st['PA other']:.1f}%), "
          f"flip rate {st['flip rate']:.3f}, reprojection median {rep:.2f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
