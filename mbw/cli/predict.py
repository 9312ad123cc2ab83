"""``mbw predict``: run a trained detector on new videos or frame folders of the same category.

Each ``--video`` file or ``--frames`` folder is one view, named ``CAM_1, CAM_2, ...`` in the
order given (``OUTPUT/views.json`` maps names to inputs); views need not have the same length.
Without boxes the whole frame is the crop (or ``--box x0,y0,x1,y1`` for every frame). Writes
per view ``OUTPUT/CAM_<k>.csv`` (DeepLabCut CSV, the heatmap peak as ``likelihood``),
``OUTPUT/annot/CAM_<k>.pkl`` (MBW-Zoo: ``W_Predictions``, ``BBox``, ``confidence`` = mean
joint peak >= ``--min-confidence``, ``joint_peak``: each joint's heatmap peak, ``W_GT`` all NaN) and with
``--labeled-video`` ``OUTPUT/CAM_<k>_labeled.mp4``. Inputs are never written to.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mbw.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", required=True, type=Path, help="detector checkpoint (.ckpt) from mbw fit")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", nargs="+", type=Path, metavar="FILE", help="video files, one per view")
    src.add_argument("--frames", nargs="+", type=Path, metavar="DIR", help="folders of images, one per view")
    parser.add_argument("--output", required=True, type=Path, help="output folder")
    parser.add_argument("--labeled-video", action="store_true", help="also write an mp4 per view with keypoints")
    parser.add_argument("--box", default=None, metavar="X0,Y0,X1,Y1", help="crop box in pixels for every frame")
    parser.add_argument("--skeleton", type=Path, default=None, help="skeleton.json the checkpoint must match")
    parser.add_argument("--min-confidence", type=float, default=0.5, help="mean peak for confidence=True")
    parser.add_argument("--batch-size", type=int, default=32, help="crops per forward pass")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"], help="where to run")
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
    import torch

    from mbw.inference import predict_keypoints
    from mbw.io.atomic import check_outside
    from mbw.io.dlc import write_dlc_csv
    from mbw.io.frames import ImageFolderSource, VideoSource, open_source
    from mbw.io.zoo import make_frames, write_view
    from mbw.models.detector import load_detector
    from mbw.sequence import MultiViewSequence, all_samples
    from mbw.skeleton import Skeleton

    inputs = [Path(p) for p in (args.video or args.frames)]
    out = Path(args.output)
    box = parse_box(args.box)
    if args.batch_size < 1:
        raise InputError(None, f"--batch-size must be >= 1, got {args.batch_size}")
    for p in inputs:
        if args.video and p.is_dir():
            raise InputError(p, "--video expects video files; use --frames for folders of images")
        if args.frames and p.exists() and not p.is_dir():
            raise InputError(p, "--frames expects folders of images; use --video for video files")
        if p.is_dir():
            check_outside(out, p)
    sources = [open_source(p) for p in inputs]  # InputError for missing/unreadable inputs
    skeleton = Skeleton.load(args.skeleton) if args.skeleton is not None else None
    device = "cuda" if args.device == "auto" and torch.cuda.is_available() else args.device
    device = "cpu" if device == "auto" else device
    model = load_detector(args.ckpt, skeleton=skeleton, map_location="cpu").to(device)
    skeleton = skeleton or model.skeleton
    names = [f"CAM_{k + 1}" for k in range(len(sources))]
    progress = not args.no_progress

    out.mkdir(parents=True, exist_ok=True)
    for name, src, path in zip(names, sources, inputs, strict=True):
        seq = MultiViewSequence([src], [name])
        n = seq.num_frames
        w, h = seq.image_size(0)
        boxes = np.full((n, 1, 4), np.nan, np.float32)
        if box is not None:
            boxes[:] = box
        W, peak = predict_keypoints(model, seq, all_samples(n, 1), boxes, batch_size=args.batch_size, progress=progress)
        W, peak = W[:, 0], peak[:, 0]  # (N, P, 2), (N, P)
        used_box = np.broadcast_to(box if box is not None else np.array([0, 0, w - 1, h - 1], np.float32), (n, 4))
        if isinstance(src, ImageFolderSource):
            index: list[str | int] = [f.name for f in src.files[:n]]
        else:
            index = list(range(n))
        write_dlc_csv(out / f"{name}.csv", W, peak, list(skeleton.names), scorer="mbw", index=index)
        frames = make_frames(
            np.full_like(W[:, None], np.nan),
            W_pred=W[:, None],
            bbox=used_box[:, None],
            confidence=(peak.mean(-1) >= args.min_confidence)[:, None],
        )[0]
        for f, c in zip(frames, peak, strict=True):
            f["joint_peak"] = c.astype(np.float64)
        write_view(out / "annot" / f"{name}.pkl", frames)
        if args.labeled_video:
            from mbw.viz import write_labeled_video

            fps = args.fps or (src.fps if isinstance(src, VideoSource) and src.fps > 0 else 30.0)
            write_labeled_video((seq.frame(0, i) for i in range(n)), W, skeleton, out / f"{name}_labeled.mp4", fps=fps)
        print(f"{name}: {path} -> {n} frames, mean heatmap peak {np.nanmean(peak):.2f}")
    from mbw.io.atomic import write_text_atomic

    views = {name: str(p) for name, p in zip(names, inputs, strict=True)}
    write_text_atomic(out / "views.json", json.dumps({"views": views, "ckpt": str(args.ckpt)}, indent=1) + "\n")
    return 0
