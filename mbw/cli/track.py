"""``mbw track``: propagate the manual labels of an MBW-Zoo folder through its video with flow.

Reads ``INPUT/images/CAM_<k>/`` (or ``CAM_<k>.mp4``; views may differ in length, as recordings
started by hand do before ``mbw sync``) and ``INPUT/annot/CAM_<k>.pkl`` (manual labels in
``W_GT``, each view's own frame numbers) and writes ``OUTPUT/annot/CAM_<k>.pkl`` with every
input key untouched plus ``W_Predictions`` (candidates for every frame, NaN where the forward-backward check failed),
``confidence`` (True on manual frames and where every joint has a candidate) and ``BBox``
(padded candidate boxes, smoothed over time). The input folder is never written. The work is
:mod:`mbw.folder_tracking`'s; this module parses the arguments into its
:class:`~mbw.folder_tracking.TrackPaths` and :class:`~mbw.folder_tracking.TrackConfig` and prints.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mbw.folder_tracking import TrackConfig, TrackPaths, track_folder
from mbw.tracking import FlowConfig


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
    parser.add_argument("--box-pad", type=float, default=TrackConfig.box_pad,
                        help="box padding: this fraction of the keypoints' larger extent on every side")
    parser.add_argument("--box-window", type=_positive, default=TrackConfig.box_window,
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


def run(args: argparse.Namespace) -> int:
    paths = TrackPaths(args.input, args.output, args.cache_dir)
    # settings that cannot work fail here (FlowConfig checks them)
    config = TrackConfig(flow=flow_config(args), box_pad=args.box_pad, box_window=args.box_window)
    done = track_folder(paths, config, progress=not args.no_progress)
    n, v = done.manual.shape
    print(
        f"mbw track: {v} views x {n} frames, {int(done.manual.sum())} manual labels; "
        f"{done.valid.mean():.1%} of joints have candidates, {done.confidence.mean():.1%} samples confident; "
        f"wrote {len(done.files)} files to {done.folder}"
    )
    return 0
