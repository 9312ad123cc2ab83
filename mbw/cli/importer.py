"""``mbw import``: labels from DeepLabCut, SLEAP, COCO or Lightning Pose to an MBW-Zoo folder.

``mbw import SRC [SRC ...] --out ROOT [--format auto|dlc|slp|nwb|coco|lp]``

SRC is a DeepLabCut project folder (or one per camera), DeepLabCut labels files (CSV or .h5,
one per view, with ``--videos``; ``CollectedData_*`` are manual labels, network outputs ``*DLC_*``
are predictions, imported as candidates with their likelihood), a folder of videos and their
DeepLabCut network outputs (predictions alone, for ``mbw lift``), a SLEAP ``.slp`` (or one per
view), an NWB file with a ``PoseEstimation`` per camera (or one file per camera;
:mod:`mbw.io.nwb`), a COCO keypoints JSON (``--images`` where its image paths start), or a
Lightning Pose multi-view project folder. ROOT gets ``annot/``, ``images/`` (links to the
videos), ``skeleton.json`` and ``views.json``; ``mbw fit --config conf/zoo_cpu.yaml --data.root ROOT`` trains on it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mbw.io.formats import IMPORT_FORMATS, read_source


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", nargs="+", type=Path, metavar="SRC", help="project folder(s) or label file(s)")
    parser.add_argument("--out", required=True, type=Path, metavar="ROOT", help="new MBW-Zoo folder to write")
    parser.add_argument("--format", choices=IMPORT_FORMATS, default="auto", help="input format (default: from SRC)")
    parser.add_argument("--videos", nargs="+", type=Path, default=None, metavar="VIDEO",
                        help="one video or frame folder per view: needed for DeepLabCut label files given "
                        "directly; for other inputs it replaces the videos the labels name")
    parser.add_argument("--images", type=Path, default=None, metavar="DIR",
                        help="COCO: the folder its image file names are relative to (default: the JSON's folder)")


def run(args: argparse.Namespace) -> int:
    from mbw.io.interchange import write_zoo_root

    kp = read_source(list(args.src), args.format, args.videos, args.images)
    if args.videos and len(args.videos) == kp.num_views:
        kp.videos = list(args.videos)  # explicit videos win over the ones the labels name
    out = write_zoo_root(kp, args.out)
    manual = int(kp.manual.sum())
    predicted = int((kp.present.any(-1) & ~kp.manual).sum())
    print(f"mbw: imported {kp.num_views} views ({', '.join(kp.view_names)}), {kp.skeleton.num_joints} joints, "
          f"{manual} manual samples and {predicted} predicted samples to {out}")
    if not manual:
        print(f"mbw: no manual labels: `mbw lift --input {out / 'annot'} --output DIR` gives 3D and flags from the "
              "predictions alone; `mbw fit` needs a few labeled frames (`mbw label`)")
    return 0
