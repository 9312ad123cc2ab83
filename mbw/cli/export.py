"""``mbw export``: a run's final labels for other tools.

``mbw export RUN --format slp|nwb|dlc|coco|csv3d --out DIR``

* ``slp``: ``DIR/labels.slp``, a video per view, user instances for your manual labels and
  predicted instances for the rest;
* ``nwb``: ``DIR/labels.nwb`` (ndx-pose: a PoseEstimation per view with per-joint confidence and
  each frame's time, the 3D as ``mbw_3d``);
* ``dlc``: ``DIR`` as a DeepLabCut project (a ``config.yaml`` DeepLabCut's loader accepts, mbw's
  extras in ``mbw.json``, manual labels in ``labeled-data/``, every frame with its likelihood in
  ``videos/<view>DLC_mbw.csv`` and ``.h5``);
* ``coco``: ``DIR/labels.json`` (COCO keypoints, one image entry per frame and view, and where
  each view's images are);
* ``csv3d``: ``DIR/points3d.csv``, the 3D per frame (canonical frame, up to scale).

Each also writes ``DIR/skeleton.json``. The likelihood of a joint is its sample's: mbw has no
per-joint confidence yet, so it is 1 for manual labels and otherwise falls from 1 to 0.5 as the
sample's residual under the shape prior grows to the acceptance threshold (halving with every
further threshold).
"""

from __future__ import annotations

import argparse
from pathlib import Path

FORMATS = ("slp", "nwb", "dlc", "coco", "csv3d")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, metavar="RUN", help="a finished run directory (mbw fit)")
    parser.add_argument("--format", choices=FORMATS, required=True, help="output format")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")


def export(kp, fmt: str, out: Path) -> list[Path]:
    """Write ``kp`` (:class:`~mbw.io.interchange.MultiViewKeypoints`) to ``out`` in ``fmt``."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if fmt == "slp":
        from mbw.io.slp import write_slp

        written.append(write_slp(kp, out / "labels.slp"))
    elif fmt == "nwb":
        from mbw.io.nwb import write_nwb

        written.append(write_nwb(kp, out / "labels.nwb"))
    elif fmt == "dlc":
        from mbw.io.dlc_project import write_dlc_project

        written.append(write_dlc_project(kp, out))
    elif fmt == "coco":
        from mbw.io.coco import write_coco_views

        written.append(write_coco_views(kp, out / "labels.json"))
    else:
        import numpy as np

        from mbw.io.csv3d import write_csv3d

        S = kp.S if kp.S is not None else np.full((kp.num_frames, kp.skeleton.num_joints, 3), np.nan)
        written.append(write_csv3d(out / "points3d.csv", S, list(kp.skeleton.names)))
    kp.skeleton.save(out / "skeleton.json")
    written.append(out / "skeleton.json")
    return written


def run(args: argparse.Namespace) -> int:
    from mbw.io.interchange import load_run

    kp = load_run(args.run)
    written = export(kp, args.format, args.out)
    print(f"mbw: exported {kp.num_views} views x {kp.num_frames} frames to " + ", ".join(map(str, written)))
    return 0
