"""``mbw lift``: 3D keypoints and outlier flags for multi-view 2D made by any tool, with no
calibration and no images.

Input, either:

* ``--input DIR``: MBW-Zoo annotations ``DIR/CAM_<k>.pkl`` where per frame ``W_GT`` holds the
  trusted labels (NaN elsewhere) and ``W_Predictions`` the candidates (NaN where missing);
* ``--dlc CAM_1.csv CAM_2.csv ... --trusted-frames FILE``: one DeepLabCut CSV per view and a
  text file of trusted frame indices (0-based, separated by whitespace or commas).

Predictions alone (a folder ``mbw import`` made from network outputs, or ``--dlc`` without
``--trusted-frames``): with no manual label at all, the trusted samples are those whose every
joint has a likelihood of at least ``--trust-likelihood`` (default 0.95); one line says how many.

The shape prior is trained on the trusted labels (and, self-supervised, on the candidates),
scores every candidate, accepts those under the calibrated threshold, and optionally retrains
on the grown set (``--rounds``). ``--output DIR`` receives the same layout (``CAM_<k>.pkl``)
with these keys added to every frame dict (the other keys are copied untouched; the input is
only read):

* ``S_Pred`` (P, 3): the frame's 3D (canonical, up to a similarity and one mirror);
* ``W_Reprojected`` (P, 2): ``S_Pred`` projected through this view's camera, every joint;
* ``W_Denoised`` (P, 2): the candidates with their poorly fitted (and missing) joints replaced
  by the reprojection, the 2D to use as labels;
* ``Camera_R`` (2, 3), ``Camera_s`` (float), ``Camera_t`` (2,): this view's weak-perspective
  camera, ``W_Reprojected = Camera_s * S_Pred @ Camera_R.T + Camera_t`` (NaN for a view
  without keypoints in that frame);
* ``uncertainty`` (float: the worst joint's residual as a fraction of the box diagonal),
  ``confidence`` (bool: accepted, always True for trusted samples) and ``BBox`` (x0, y0, x1,
  y1 of ``W_Denoised``). The work is :mod:`mbw.lifting`'s.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.filters import ThresholdRule
from mbw.io.atomic import check_outside
from mbw.io.zoo import save_zoo
from mbw.lifting import TRUST_LIKELIHOOD, check_input, fit_rounds, lift_prior_config, lifted_frames, load_input


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--input", type=Path, help="MBW-Zoo annotation folder (CAM_<k>.pkl)")
    parser.add_argument("--output", type=Path, required=True, help="folder for the annotated CAM_<k>.pkl")
    parser.add_argument(
        "--dlc", type=Path, nargs="+", help="one DeepLabCut CSV per view (instead of --input)"
    )
    parser.add_argument("--trusted-frames", type=Path, help="with --dlc: text file of trusted frame indices")
    parser.add_argument(
        "--trust-likelihood", type=float, default=TRUST_LIKELIHOOD, metavar="P",
        help="without manual labels (predictions alone): trust the samples whose every joint has a likelihood "
        f">= P (default {TRUST_LIKELIHOOD})",
    )
    parser.add_argument(
        "--rounds", type=int, default=1, help="train/score rounds; later rounds add accepted samples"
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="fixed accept threshold (fraction of box diagonal); default: calibrated",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=None, help="training steps per round")
    parser.add_argument(
        "--save-prior", type=Path, default=None, help="write the trained prior here (torch file)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar of the prior's training")
    parser.add_argument(
        "--prior-set", nargs="+", default=[], metavar="PART.FIELD=VALUE",
        help="prior settings, e.g. model.dims=256,128,64 model.bottleneck=16 training.lr=0.002 "
        "training.max_steps=4000 training.anneal_steps=600 (the code's schedule; the lift's is 2500 and 375 "
        "steps: see docs/benchmarks.md)",
    )


def run(args: argparse.Namespace) -> int:
    inp = load_input(args.input, args.dlc, args.trusted_frames, args.trust_likelihood)
    source, names, frames, W, trusted, files, note = (inp.source, inp.names, inp.frames, inp.W, inp.trusted,
                                                      inp.files, inp.note)
    out_dir: Path = args.output
    if source is not None:
        check_outside(out_dir, source)
    for f in files:
        if out_dir.resolve() == Path(f).resolve().parent:
            raise InputError(out_dir, f"the output folder must not be the folder of the input {Path(f).name}")
    if args.save_prior is not None and source is not None:
        check_outside(args.save_prior, source, "the prior file (--save-prior)")
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(out_dir, "exists and is not a folder")
    if args.rounds < 1:
        raise InputError(None, f"--rounds must be at least 1, got {args.rounds}")
    try:
        cfg = lift_prior_config(args.seed).with_overrides(args.prior_set)
    except ValueError as exc:
        raise InputError(None, f"--prior-set: {exc}") from None
    if args.threshold is not None:
        cfg.threshold = ThresholdRule(mode="fixed", value=float(args.threshold), floor=cfg.threshold.floor)
    if args.max_steps is not None:
        cfg.training.max_steps = int(args.max_steps)
    cfg.runtime.progress_bar = not args.no_progress
    check_input(inp, cfg, "" if note is None else
                f" ({note.split(': ', 1)[1]}: lower --trust-likelihood, or label a few frames with mbw label)")
    if note is not None:
        print(note, file=sys.stderr)

    flt, result = fit_rounds(W, trusted, cfg, args.rounds)
    save_zoo(out_dir, names, lifted_frames(frames, result, trusted))
    if args.save_prior is not None:
        flt.save(args.save_prior)
    cand = np.isfinite(W).all(-1).any(-1) & ~trusted
    print(
        f"mbw lift: {W.shape[0]} frames, {W.shape[1]} views, {W.shape[2]} joints; trained on "
        f"{int(trusted.any(1).sum())} trusted frames in {flt.train_seconds:.1f} s; accepted "
        f"{int((result.accept & cand).sum())} of {int(cand.sum())} candidate samples "
        f"(threshold {flt.threshold:.3f}); wrote {os.fspath(out_dir)}"
    )
    return 0
