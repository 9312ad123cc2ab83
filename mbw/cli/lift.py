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
  y1 of ``W_Denoised``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from mbw.boxes import tight_boxes
from mbw.errors import InputError
from mbw.filters import ThresholdRule
from mbw.io.atomic import check_outside
from mbw.io.zoo import (
    KEY_BBOX,
    KEY_CAMERA_R,
    KEY_CAMERA_S,
    KEY_CAMERA_T,
    KEY_CONFIDENCE,
    KEY_S_PRED,
    KEY_UNCERTAINTY,
    KEY_W_DENOISED,
    KEY_W_GT,
    KEY_W_PRED,
    KEY_W_REPROJ,
    load_zoo,
    save_zoo,
    stack_likelihood,
)
from mbw.prior import PriorConfig, ShapePriorFilter

#: without manual labels, samples whose every joint is at least this likely are trusted
TRUST_LIKELIHOOD = 0.95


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
    parser.add_argument(
        "--prior-set", nargs="+", default=[], metavar="PART.FIELD=VALUE",
        help="prior settings, e.g. model.dims=256,128,64 model.bottleneck=16 training.lr=0.002 "
        "training.max_steps=4000 training.patience=80 (more accurate 3D, slower: see docs/benchmarks.md)",
    )


def _read_trusted_frames(path: Path, n: int) -> np.ndarray:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read ({exc})") from None
    try:
        idx = np.array([int(t) for t in text.replace(",", " ").split()], dtype=np.int64)
    except ValueError:
        raise InputError(
            path, "expected integer frame indices separated by spaces, commas or newlines"
        ) from None
    bad = idx[(idx < 0) | (idx >= n)]
    if bad.size:
        raise InputError(path, f"frame index {int(bad[0])} is out of range for {n} frames")
    return np.unique(idx)


def _load(
    args: argparse.Namespace,
) -> tuple[Path | None, list[str], list[list[dict]], np.ndarray, np.ndarray, list[Path], str | None]:
    """-> (source dir, view names, frames, W (N,V,P,2), trusted (N,V), per-view source files, the
    line saying which samples are trusted when they come from likelihoods)."""
    if args.dlc:
        from mbw.io.dlc import read_dlc_views

        if args.input is not None:
            raise InputError(args.input, "give either --input or --dlc, not both")
        W, lik, _ = read_dlc_views(args.dlc)
        note = None
        if args.trusted_frames is None:
            trusted, note = _trust_by_likelihood(W, lik, args.trust_likelihood, args.dlc[0])
        else:
            idx = _read_trusted_frames(args.trusted_frames, W.shape[0])
            trusted = np.zeros(W.shape[:2], bool)
            trusted[idx] = True
            trusted &= np.isfinite(W).all(-1).any(-1)
        names = [f"CAM_{k + 1}" for k in range(W.shape[1])]
        W_gt = np.where(trusted[:, :, None, None], W, np.nan)
        frames = [
            [
                {KEY_W_GT: W_gt[i, v].astype(np.float64), KEY_W_PRED: W[i, v].astype(np.float64)}
                for i in range(W.shape[0])
            ]
            for v in range(W.shape[1])
        ]
        return None, names, frames, W.astype(np.float32), trusted, list(args.dlc), note
    if args.input is None:
        raise InputError(None, "give --input DIR (MBW-Zoo annotations) or --dlc CSV... --trusted-frames FILE")
    z = load_zoo(args.input)
    files = [args.input / f"{n}.pkl" for n in z.view_names]
    if z.W_pred is None:
        raise InputError(args.input, f"no frame has '{KEY_W_PRED}' (the candidates to lift)")
    trusted = z.manual  # (N, V)
    W = np.where(trusted[:, :, None, None], z.W_gt, z.W_pred).astype(np.float32)
    note = None
    if not trusted.any():  # predictions alone (e.g. a network's output, imported)
        lik = stack_likelihood(z, files)
        if lik is None:
            lik = np.full(W.shape[:3], np.nan, np.float32)
        trusted, note = _trust_by_likelihood(W, lik, args.trust_likelihood, args.input)
    return args.input, z.view_names, z.frames, W, trusted, files, note


def _trust_by_likelihood(W: np.ndarray, lik: np.ndarray, threshold: float, where: Path) -> tuple[np.ndarray, str]:
    """(N, V) bool: with no manual label, the samples whose every joint is present with a
    likelihood of at least ``threshold``; and the line that says so."""
    if not 0 < threshold <= 1:
        raise InputError(None, f"--trust-likelihood must be in (0, 1], got {threshold}")
    with np.errstate(invalid="ignore"):
        trusted = np.all(np.isfinite(W).all(-1) & (lik >= threshold), axis=-1)
    return trusted, (f"mbw lift: no manual labels in {os.fspath(where)}: trusting the {int(trusted.sum())} of "
                     f"{int(np.isfinite(W).all(-1).any(-1).sum())} samples whose every joint has likelihood >= "
                     f"{threshold:g} (--trust-likelihood)")


def _check(
    W: np.ndarray, trusted: np.ndarray, files: list[Path], source: Path | None, cfg: PriorConfig, hint: str = ""
) -> None:
    present = np.isfinite(W).all(-1)  # (N, V, P)
    for v in range(W.shape[1]):
        if not present[:, v].any():
            raise InputError(files[v], "every keypoint of this view is NaN (no usable 2D)")
    n_trusted = int(trusted.any(1).sum())
    if n_trusted < cfg.training.min_trusted_frames:
        where = source if source is not None else files[0]
        raise InputError(
            where,
            f"only {n_trusted} trusted frame(s); the shape prior needs at least "
            f"{cfg.training.min_trusted_frames} frames with trusted 2D labels{hint}",
        )


def run(args: argparse.Namespace) -> int:
    source, names, frames, W, trusted, files, note = _load(args)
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
        cfg = PriorConfig(seed=args.seed).with_overrides(args.prior_set)
    except ValueError as exc:
        raise InputError(None, f"--prior-set: {exc}") from None
    if args.threshold is not None:
        cfg.threshold = ThresholdRule(mode="fixed", value=float(args.threshold), floor=cfg.threshold.floor)
    if args.max_steps is not None:
        cfg.training.max_steps = int(args.max_steps)
    _check(W, trusted, files, source, cfg, "" if note is None else
           f" ({note.split(': ', 1)[1]}: lower --trust-likelihood, or label a few frames with mbw label)")
    if note is not None:
        print(note, file=sys.stderr)

    labeled = trusted.copy()
    flt: ShapePriorFilter | None = None
    result = None
    for _ in range(args.rounds):
        flt = ShapePriorFilter(cfg).fit(W, labeled)
        result = flt.score(W)
        labeled = trusted | result.accept
    assert flt is not None and result is not None
    result.upright()  # S_Pred with +z up, the cameras turned with it
    assert result.S is not None  # the shape prior always gives 3D
    confidence = result.accept | trusted
    W_hat = result.W_hat
    assert result.W_reproj is not None and result.cameras is not None
    cams = result.cameras
    box = tight_boxes(W_hat)  # (N, V, 4); NaN for samples with no joint
    out_frames: list[list[dict]] = []
    for v in range(len(names)):
        view = []
        for i, frame in enumerate(frames[v]):
            d = dict(frame)
            d[KEY_S_PRED] = result.S[i].astype(np.float64)
            d[KEY_W_REPROJ] = result.W_reproj[i, v].astype(np.float64)
            d[KEY_W_DENOISED] = W_hat[i, v].astype(np.float64)
            d[KEY_CAMERA_R] = cams["R"][i, v].astype(np.float64)
            d[KEY_CAMERA_S] = float(cams["s"][i, v])
            d[KEY_CAMERA_T] = cams["t"][i, v].astype(np.float64)
            d[KEY_UNCERTAINTY] = (
                float(result.score[i, v]) if np.isfinite(result.score[i, v]) else float("nan")
            )
            d[KEY_CONFIDENCE] = bool(confidence[i, v])
            d[KEY_BBOX] = box[i, v].astype(np.float64)
            view.append(d)
        out_frames.append(view)
    save_zoo(out_dir, names, out_frames)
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
