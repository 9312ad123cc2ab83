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

Each also writes ``DIR/skeleton.json``. The likelihood of a joint is the run's per-joint
likelihood (:mod:`mbw.likelihood`), 1 for manual labels. The dispatch is :mod:`mbw.io.formats`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mbw.io.formats import EXPORT_FORMATS, write_format


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=Path, metavar="RUN", help="a finished run directory (mbw fit)")
    parser.add_argument("--format", choices=EXPORT_FORMATS, required=True, help="output format")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")


def run(args: argparse.Namespace) -> int:
    from mbw.io.interchange import load_run

    kp = load_run(args.run)
    written = write_format(kp, args.format, args.out)
    print(f"mbw: exported {kp.num_views} views x {kp.num_frames} frames to " + ", ".join(map(str, written)))
    return 0
