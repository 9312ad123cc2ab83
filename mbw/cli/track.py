"""``mbw track``: propagate the manual labels of an MBW-Zoo folder through its video with flow.

Reads ``INPUT/images/CAM_<k>/`` (or ``CAM_<k>.mp4``; views may differ in length, as recordings
started by hand do before ``mbw sync``) and ``INPUT/annot/CAM_<k>.pkl`` (manual labels in
``W_GT``, each view's own frame numbers) and writes ``OUTPUT/annot/CAM_<k>.pkl`` with every
input key untouched plus ``W_Predictions`` (candidates for every frame, NaN where the forward-backward check failed),
``confidence`` (True on manual frames and where every joint has a candidate) and ``BBox``
(padded candidate boxes, smoothed over time). The input folder is never written.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np

from mbw.boxes import CANDIDATE_PAD
from mbw.errors import InputError
from mbw.io.atomic import check_outside
from mbw.io.zoo import KEY_BBOX, KEY_CONFIDENCE, KEY_W_PRED, is_view_name
from mbw.tracking import FlowConfig, TrackResult


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--input", required=True, type=Path, help="MBW-Zoo folder with images/ and annot/")
    parser.add_argument("--output", required=True, type=Path, help="output folder (annot/ is written there)")
    d = FlowConfig()
    parser.add_argument(
        "--backend",
        default=d.backend,
        choices=["lk", "dis", "raft", "raft_large", "raft_small"],
        help="flow backend (default: lk, OpenCV Lucas-Kanade; raft needs --weights)",
    )
    parser.add_argument("--weights", type=Path, default=None, help="local RAFT weights file (.pth)")
    parser.add_argument("--fb-threshold", type=float, default=d.fb_threshold,
                        help=f"forward-backward tolerance per step in pixels (default {d.fb_threshold:g})")
    parser.add_argument("--min-ncc", type=float, default=d.min_ncc,
                        help=f"least patch correlation of consecutive frames to keep a joint (default {d.min_ncc})")
    parser.add_argument("--no-patch-check", action="store_true", help="forward-backward check only")
    parser.add_argument("--ncc-radius", type=int, default=d.ncc_radius,
                        help=f"half-size of the patch compared, pixels (default {d.ncc_radius})")
    parser.add_argument("--max-distance", type=int, default=d.max_distance,
                        help="stop tracks this many frames from a label")
    parser.add_argument("--merge", choices=["error", "blend"], default=d.merge, help="how forward and backward meet")
    parser.add_argument("--agree", type=float, default=d.agree,
                        help="drop joints whose forward and backward tracks disagree by more than this fraction "
                        "of the keypoint diagonal (default: off)")
    parser.add_argument(
        "--drift",
        choices=["linear", "none"],
        default=d.drift or "none",
        help="remove each track's error at the next label linearly along it (default) or not",
    )
    parser.add_argument("--drift-gate", type=float, default=d.drift_gate,
                        help="drop tracks arriving at the next label further than this fraction of the keypoint "
                        "diagonal (default: off)")
    parser.add_argument("--batch-size", type=int, default=d.batch_size, help="segments tracked in lockstep")
    parser.add_argument("--box-pad", type=float, default=CANDIDATE_PAD,
                        help="box padding: this fraction of the keypoints' larger extent on every side")
    parser.add_argument("--box-window", type=_positive, default=5,
                        help="frames in the box smoothing window (1: no smoothing)")
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="reuse tracks cached here (default: none)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _positive(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def flow_config(args: argparse.Namespace) -> FlowConfig:
    """The :class:`~mbw.models.flow.FlowConfig` the command line asks for (``fit`` reads the same
    settings from ``bootstrap.flow``)."""
    return FlowConfig(
        backend=args.backend, weights=None if args.weights is None else str(args.weights),
        fb_threshold=args.fb_threshold, min_ncc=None if args.no_patch_check else args.min_ncc,
        ncc_radius=args.ncc_radius, max_distance=args.max_distance, merge=args.merge, agree=args.agree,
        drift=None if args.drift == "none" else args.drift, drift_gate=args.drift_gate,
        batch_size=args.batch_size, cache=args.cache_dir is not None,
    )


def _check_no_extra_views(images: Path, annot: Path, names: list[str]) -> None:
    """A ``CAM_<k>`` view under ``images`` without ``annot/CAM_<k>.pkl`` is an InputError."""
    from mbw.io.frames import VIDEO_SUFFIXES

    if not images.is_dir():
        return
    for p in sorted(images.iterdir()):
        name = p.name if p.is_dir() else p.stem
        is_view = p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES
        if is_view and is_view_name(name) and name not in names:
            raise InputError(
                p, f"view {name} has frames but no annotation file {annot / (name + '.pkl')}"
            )


def run(args: argparse.Namespace) -> int:
    from mbw.boxes import sequence_boxes
    from mbw.io.zoo import load_zoo, save_zoo
    from mbw.models.flow import propagate
    from mbw.models.flow_backends import check_weights_file
    from mbw.sequence import MultiViewSequence, validate_labels

    inp, out = Path(args.input), Path(args.output)
    if not inp.is_dir():
        raise InputError(inp, "input folder not found")
    check_outside(out, inp)
    flow = flow_config(args)  # settings that cannot work fail here (FlowConfig checks them)
    if flow.weights is not None:
        check_weights_file(flow.weights, "raft_small" if flow.backend == "raft_small" else "raft_large")

    annot = inp / "annot"
    zoo = load_zoo(annot)
    _check_no_extra_views(inp / "images", annot, zoo.view_names)
    # views may differ in length (cameras started by hand, not yet synced: mbw sync uses these tracks)
    seq = MultiViewSequence.from_folder(inp / "images", view_names=zoo.view_names,
                                        offsets=[0] * len(zoo.view_names))
    lengths = [len(s) for s in seq.sources]
    if max(lengths) != zoo.num_frames:
        raise InputError(
            inp / "images",
            f"the longest video has {max(lengths)} frames but the annotations list {zoo.num_frames}",
        )
    manual = zoo.manual
    W_manual = np.where(manual[..., None, None], zoo.W_gt, np.nan).astype(np.float32)
    if len(set(lengths)) == 1:
        validate_labels(seq, zoo.W_gt, manual, annot)
        result = propagate(seq, W_manual, manual, flow, cache_dir=args.cache_dir,
                           progress=not args.no_progress)
    else:  # each view on its own (flow never crosses views)
        W_all = np.full(W_manual.shape, np.nan, np.float32)
        fb, dist = np.full(W_manual.shape[:3], np.nan), np.full(manual.shape, np.inf)
        for v, (src, name) in enumerate(zip(seq.sources, seq.view_names, strict=True)):
            one = MultiViewSequence([src], [name])
            n = lengths[v]
            validate_labels(one, zoo.W_gt[:, v:v + 1], manual[:, v:v + 1], annot)
            part = propagate(one, W_manual[:n, v:v + 1], manual[:n, v:v + 1], flow,
                             cache_dir=args.cache_dir, progress=not args.no_progress)
            W_all[:n, v], fb[:n, v], dist[:n, v] = part.W[:, 0], part.fb_error[:, 0], part.distance[:, 0]
        result = TrackResult(W=W_all, fb_error=fb, distance=dist)
    sizes = np.array([seq.image_size(v) for v in range(seq.num_views)], np.float64)  # (V, 2)
    box = sequence_boxes(result.W, sizes, pad=args.box_pad, window=args.box_window, grow=None)
    valid = result.valid  # (N, V, P)
    confidence = manual | valid.all(-1)

    frames = copy.deepcopy(zoo.frames)
    for v, view in enumerate(frames):
        for i, f in enumerate(view):
            f[KEY_W_PRED] = result.W[i, v].astype(np.float64)
            f[KEY_CONFIDENCE] = bool(confidence[i, v])
            f[KEY_BBOX] = box[i, v].astype(np.float64)
    paths = save_zoo(out / "annot", zoo.view_names, frames)
    n, v = manual.shape
    print(
        f"mbw track: {v} views x {n} frames, {int(manual.sum())} manual labels; "
        f"{valid.mean():.1%} of joints have candidates, {confidence.mean():.1%} samples confident; "
        f"wrote {len(paths)} files to {out / 'annot'}"
    )
    return 0
