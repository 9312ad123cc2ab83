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

from mbw.errors import InputError

FORMATS = ("auto", "dlc", "slp", "nwb", "coco", "lp")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("src", nargs="+", type=Path, metavar="SRC", help="project folder(s) or label file(s)")
    parser.add_argument("--out", required=True, type=Path, metavar="ROOT", help="new MBW-Zoo folder to write")
    parser.add_argument("--format", choices=FORMATS, default="auto", help="input format (default: from SRC)")
    parser.add_argument("--videos", nargs="+", type=Path, default=None, metavar="VIDEO",
                        help="one video or frame folder per view: needed for DeepLabCut label files given "
                        "directly; for other inputs it replaces the videos the labels name")
    parser.add_argument("--images", type=Path, default=None, metavar="DIR",
                        help="COCO: the folder its image file names are relative to (default: the JSON's folder)")


def detect_format(src: list[Path]) -> str:
    """The input format of SRC from suffixes and folder contents; InputError if unknown."""
    from mbw.io.dlc_project import is_dlc_project, prediction_files
    from mbw.io.lightning_pose import is_lightning_pose_project

    for p in src:
        if not p.exists():
            raise InputError(p, "not found")
    suffixes = {p.suffix.lower() for p in src if p.is_file()}
    if all(p.is_file() for p in src):
        if suffixes == {".slp"}:
            return "slp"
        if suffixes == {".nwb"}:
            return "nwb"
        if suffixes == {".json"} and len(src) == 1:
            return "coco"
        if suffixes <= {".csv", ".h5"}:
            return "dlc"
    if all(is_dlc_project(p) for p in src):
        return "dlc"
    if len(src) == 1 and is_lightning_pose_project(src[0]):
        return "lp"
    if len(src) == 1 and src[0].is_dir() and prediction_files(src[0]):
        return "dlc"  # a folder of videos and their DeepLabCut network outputs
    raise InputError(src[0], "cannot tell the format (a DeepLabCut project, .csv/.h5 labels, a folder of "
                     "DeepLabCut network outputs, .slp, .nwb, COCO .json or a Lightning Pose project); give --format")


def read_source(src: list[Path], fmt: str, videos: list[Path] | None = None, images: Path | None = None):
    """Read SRC as :class:`~mbw.io.interchange.MultiViewKeypoints`."""
    fmt = detect_format(src) if fmt == "auto" else fmt
    if fmt == "dlc":
        if all(p.is_dir() for p in src):
            from mbw.io.dlc_project import is_dlc_project, read_dlc_predictions, read_dlc_projects

            if len(src) == 1 and not is_dlc_project(src[0]):
                return read_dlc_predictions(src[0])
            return read_dlc_projects(src)
        if not videos:
            raise InputError(src[0], "DeepLabCut label files need --videos (one video or frame folder per view)")
        from mbw.io.dlc_project import read_dlc_files

        return read_dlc_files(src, videos)
    if fmt == "nwb":
        from mbw.io.nwb import read_nwb

        return read_nwb(src)
    if fmt == "slp":
        from mbw.io.slp import read_sleap

        return read_sleap(src, videos=videos)
    if fmt == "coco":
        from mbw.io.coco import read_coco_views

        if len(src) != 1:
            raise InputError(src[1], "give one COCO file with every view")
        return read_coco_views(src[0], images)
    from mbw.io.lightning_pose import read_lightning_pose

    if len(src) != 1:
        raise InputError(src[1], "give one Lightning Pose project folder")
    return read_lightning_pose(src[0], videos)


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
