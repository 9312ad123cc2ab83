"""``mbw predict``: run a trained detector on new videos or frame folders of the same category.

Each ``--video`` file or ``--frames`` folder is one view, named ``CAM_1, CAM_2, ...`` in the
order given (``OUTPUT/views.json`` maps names to inputs); views need not have the same length.
Without boxes the whole frame is the crop (or ``--box x0,y0,x1,y1`` for every frame). Writes
per view ``OUTPUT/CAM_<k>.csv`` (DeepLabCut CSV, the heatmap peak as ``likelihood``),
``OUTPUT/annot/CAM_<k>.pkl`` (MBW-Zoo: ``W_Predictions``, ``BBox``, ``confidence`` = mean
joint peak >= ``--min-confidence``, ``joint_peak``: each joint's heatmap peak, ``W_GT`` all NaN) and with
``--labeled-video`` ``OUTPUT/CAM_<k>_labeled.mp4``. Inputs are never written to. The work is
:mod:`mbw.predict_videos`'s; this module parses the arguments into its
:class:`~mbw.predict_videos.PredictConfig` and prints a line per view.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.predict_videos import PredictConfig, ViewPrediction, predict_videos


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", required=True, type=Path, help="detector checkpoint (.ckpt) from mbw fit")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", nargs="+", type=Path, metavar="FILE", help="video files, one per view")
    src.add_argument("--frames", nargs="+", type=Path, metavar="DIR", help="folders of images, one per view")
    parser.add_argument("--output", required=True, type=Path, help="output folder")
    parser.add_argument("--labeled-video", action="store_true", help="also write an mp4 per view with keypoints")
    parser.add_argument("--box", default=None, metavar="X0,Y0,X1,Y1", help="crop box in pixels for every frame")
    parser.add_argument("--skeleton", type=Path, default=None, help="skeleton.json the checkpoint must match")
    parser.add_argument("--min-confidence", type=float, default=PredictConfig.min_confidence,
                        help="mean peak for confidence=True")
    parser.add_argument("--batch-size", type=int, default=PredictConfig.batch_size, help="crops per forward pass")
    parser.add_argument("--device", default=PredictConfig.device, choices=["auto", "cpu", "cuda"], help="where to run")
    parser.add_argument("--fps", type=float, default=None, help="labeled-video frame rate (default: input's or 30)")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def parse_box(text: str | None) -> np.ndarray | None:
    """``"x0,y0,x1,y1"`` -> (4,) float32; InputError for anything else."""
    if text is None:
        return None
    try:
        box = np.array([float(t) for t in text.split(",")], np.float32)
    except ValueError:
        box = np.zeros(0, np.float32)
    if box.shape != (4,) or not np.isfinite(box).all() or box[2] <= box[0] or box[3] <= box[1]:
        raise InputError(None, f"--box must be x0,y0,x1,y1 with x1 > x0 and y1 > y0, got {text!r}")
    return box


def run(args: argparse.Namespace) -> int:
    box = parse_box(args.box)
    config = PredictConfig(box=None if box is None else (float(box[0]), float(box[1]), float(box[2]), float(box[3])),
                           min_confidence=args.min_confidence, batch_size=args.batch_size, device=args.device,
                           labeled_video=args.labeled_video, fps=args.fps)

    def said(view: ViewPrediction) -> None:
        print(f"{view.name}: {view.path} -> {view.num_frames} frames, mean heatmap peak {np.nanmean(view.peak):.2f}")

    predict_videos(args.ckpt, args.video or args.frames, "video" if args.video else "frames", args.output, config,
                   skeleton=args.skeleton, progress=not args.no_progress, on_view=said)
    return 0
