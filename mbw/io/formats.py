"""Which reader and writer each format name of ``mbw import`` and ``mbw export`` means: the
dispatch between the commands and the format modules (each in its own module of :mod:`mbw.io`,
to and from :class:`~mbw.io.interchange.MultiViewKeypoints`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mbw.errors import InputError

#: ``mbw import --format``: DeepLabCut, SLEAP, NWB, COCO, Lightning Pose (``auto``: from the files)
IMPORT_FORMATS = ("auto", "dlc", "slp", "nwb", "coco", "lp")
#: ``mbw export --format``
EXPORT_FORMATS = ("slp", "nwb", "dlc", "coco", "csv3d")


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
    """Read SRC as :class:`~mbw.io.interchange.MultiViewKeypoints`; ``fmt`` is one of
    :data:`IMPORT_FORMATS` (``auto``: :func:`detect_format`)."""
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


def write_format(kp, fmt: str, out: Path) -> list[Path]:
    """Write ``kp`` (:class:`~mbw.io.interchange.MultiViewKeypoints`) to the folder ``out`` in ``fmt``
    (one of :data:`EXPORT_FORMATS`), with ``skeleton.json`` beside it; the files written."""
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
        from mbw.io.csv3d import write_csv3d

        S = kp.S if kp.S is not None else np.full((kp.num_frames, kp.skeleton.num_joints, 3), np.nan)
        written.append(write_csv3d(out / "points3d.csv", S, list(kp.skeleton.names)))
    kp.skeleton.save(out / "skeleton.json")
    written.append(out / "skeleton.json")
    return written
