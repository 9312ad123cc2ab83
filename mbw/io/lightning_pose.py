"""Lightning Pose multi-view projects: ``CollectedData_<view>.csv`` per view (DeepLabCut CSV
layout, rows indexed by ``labeled-data/<session>_<view>/img<frame>.png``) and the views' videos
in ``videos/``, each named exactly as its labeled-data folder (``videos/<session>_<view>.mp4``),
or given in view order (``videos=``, ``mbw import --videos``). A video is never chosen by a
partial name. Where the labeled frames are stored as images (``labeled-data/.../img<frame>.png``),
each must show the video frame its labels are put on (:func:`mbw.io.frames.check_frames_match`),
else the import is refused naming the first image that does not. One recording session per
import: labels that point into several sessions' folders of a view are refused, since their frame
numbers belong to different videos.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.dlc import frame_number, read_dlc_csv
from mbw.io.dlc_project import infer_pairs
from mbw.io.frames import VIDEO_SUFFIXES, check_frames_match
from mbw.io.interchange import MultiViewKeypoints, check_same_skeleton
from mbw.io.zoo import natural_key
from mbw.skeleton import Skeleton


def is_lightning_pose_project(path: Path) -> bool:
    """A folder with ``CollectedData_<view>.csv`` files at its top (DeepLabCut keeps them deeper)."""
    return path.is_dir() and any(path.glob("CollectedData_*.csv"))


def read_lightning_pose(project: str | os.PathLike,
                        videos: Sequence[str | os.PathLike] | None = None) -> MultiViewKeypoints:
    """Read a Lightning Pose multi-view project folder (see module docstring); ``videos``: one
    video (or frame folder) per view, in the views' order, instead of those in ``videos/``."""
    project = Path(project)
    csvs = sorted((p for p in project.glob("CollectedData_*.csv") if not p.stem.endswith("_new")),
                  key=lambda p: natural_key(p.name))
    if not csvs:
        raise InputError(project, "not a Lightning Pose project: no CollectedData_<view>.csv files")
    views = [p.stem[len("CollectedData_"):] for p in csvs]
    read = [read_dlc_csv(p) for p in csvs]
    names = check_same_skeleton([r[2] for r in read], csvs)
    videos_dir = project / "videos"
    all_videos = sorted(p for p in videos_dir.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES) \
        if videos_dir.is_dir() else []
    if videos is not None and len(videos) != len(views):
        raise InputError(project, f"{len(views)} views ({', '.join(views)}) but {len(videos)} --videos")
    chosen: list[Path | None] = []
    placed = []
    for k, (view, path, (W, lik, _, index)) in enumerate(zip(views, csvs, read, strict=True)):
        folders = sorted({str(Path(i.replace("\\", "/")).parent) for i in index})
        if len(folders) > 1:
            raise InputError(path, f"labels from {len(folders)} sessions ({', '.join(folders[:3])}...): "
                             "import one session at a time")
        session = Path(folders[0]).name if folders else view
        if videos is not None:
            video = Path(videos[k])
        else:
            match = [v for v in all_videos if v.stem == session]
            if len(match) != 1:
                found = f"{len(match)} videos named {session}" if match else f"no video named {session}"
                raise InputError(videos_dir, f"view {view}: {found}.* (a session's video has the name of its "
                                 f"labeled-data folder); rename it, or give --videos (one per view: "
                                 f"{', '.join(views)})")
            video = match[0]
        frames = [frame_number(i, str(path)) for i in index]
        stored = [(project / i.replace("\\", "/"), f) for i, f in zip(index, frames, strict=True)]
        check_frames_match([(img, f) for img, f in stored if img.is_file()], video)
        chosen.append(video)
        placed.append((frames, W, lik))
    n = 1 + max(max(f, default=-1) for f, _, _ in placed)
    v, p = len(views), len(names)
    Wa = np.full((n, v, p, 2), np.nan, np.float32)
    la = np.full((n, v, p), np.nan, np.float32)
    for k, (frames, W, lik) in enumerate(placed):
        Wa[frames, k], la[frames, k] = W, lik
    return MultiViewKeypoints(view_names=views, W=Wa, skeleton=Skeleton(names=tuple(names),
                              pairs=tuple(infer_pairs({}, names))), likelihood=la, videos=chosen,
                              source=", ".join(map(str, csvs)))
