"""DeepLabCut projects: import their manual labels (and machine labels) as views, export mbw's.

A project is a folder with ``config.yaml`` and ``labeled-data/<video>/CollectedData_<scorer>.csv``
(or ``.h5``). Its views are either its ``labeled-data`` folders (one project whose videos are
named by camera) or the projects themselves (one project per camera, each with one video). A
view's video is the ``video_sets`` entry of the config with the folder's name as its stem, else
``videos/<name>.*`` in the project. Machine labels (``<video>DLC_<scorer>.csv|h5``, beside the
video or in ``videos/``) become the non-manual samples, with their likelihood.

:func:`write_dlc_project` writes mbw's labels as such a project: ``config.yaml``, the manual
labels in ``labeled-data/<view>/CollectedData_mbw.csv`` (and ``.h5`` with pandas + PyTables),
the labeled frames as ``img<frame>.png`` beside them, and every frame with its likelihood in
``videos/<view>DLC_mbw.csv`` (and ``.h5``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic
from mbw.io.dlc import frame_number, read_dlc_csv, write_dlc_csv, write_dlc_h5
from mbw.io.frames import VIDEO_SUFFIXES
from mbw.io.interchange import MultiViewKeypoints, check_same_skeleton
from mbw.io.zoo import natural_key
from mbw.skeleton import Skeleton, pairs_from_names

SCORER = "mbw"


def is_dlc_project(path: Path) -> bool:
    return path.is_dir() and (path / "config.yaml").is_file() and (path / "labeled-data").is_dir()


def _config(project: Path) -> dict:
    path = project / "config.yaml"
    try:
        cfg = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(path, f"not a readable DeepLabCut config ({' '.join(str(exc).split())[:120]})") from None
    if not isinstance(cfg, dict):
        raise InputError(path, "not a DeepLabCut config: expected a mapping with 'bodyparts'")
    if cfg.get("multianimalproject"):
        raise InputError(path, "multi-animal DeepLabCut project: mbw labels one animal (not supported yet)")
    return cfg


def _labels_file(folder: Path) -> Path:
    files = sorted(folder.glob("CollectedData_*.csv")) or sorted(folder.glob("CollectedData_*.h5"))
    if not files:
        raise InputError(folder, "no CollectedData_<scorer>.csv or .h5 in this labeled-data folder")
    return files[0]


def _find_video(project: Path, cfg: dict, name: str) -> Path | None:
    mine = cfg.get("mbw_videos")  # written by mbw: view name -> video
    if isinstance(mine, dict) and name in mine and Path(str(mine[name])).exists():
        return Path(str(mine[name]))
    sets = cfg.get("video_sets") or {}
    candidates = [Path(str(k)) for k in (sets.keys() if isinstance(sets, dict) else sets)]
    for c in candidates:
        if c.stem == name or c.name == name:
            c = c if c.is_absolute() else project / c
            if c.exists():
                return c
    for c in sorted((project / "videos").glob(f"{name}.*")) if (project / "videos").is_dir() else []:
        if c.suffix.lower() in VIDEO_SUFFIXES:
            return c
    return None


def _machine_file(project: Path, video: Path | None, name: str) -> Path | None:
    places = [project / "videos"] + ([video.parent] if video is not None else [])
    stems = [name] + ([video.stem] if video is not None and video.stem != name else [])
    for d in places:
        for stem in stems:
            for ext in (".csv", ".h5"):
                found = sorted(d.glob(f"{stem}DLC*{ext}")) if d.is_dir() else []
                if found:
                    return found[0]
    return None


def _rows_to_frames(W: np.ndarray, lik: np.ndarray, index: list[str], path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Place the rows of one labels file by frame number: (n, P, 2) and (n, P)."""
    frames = [frame_number(i, str(path)) for i in index]
    n = 1 + max(frames, default=-1)
    Wf = np.full((n, *W.shape[1:]), np.nan, np.float32)
    lf = np.full((n, W.shape[1]), np.nan, np.float32)
    for row, f in enumerate(frames):
        Wf[f], lf[f] = W[row], lik[row]
    return Wf, lf


@dataclass
class _View:
    """One view of a project: joint names, video, manual labels (n, P, 2) and likelihood (n, P),
    machine labels (m, P, 2) and likelihood (m, P) when the project has them, the labels file."""

    names: list[str]
    video: Path | None
    W: np.ndarray
    lik: np.ndarray
    W_pred: np.ndarray | None
    lik_pred: np.ndarray | None
    labels: Path


def _read_view(project: Path, cfg: dict, folder: Path) -> _View:
    labels = _labels_file(folder)
    W, lik, names, index = read_dlc_csv(labels)
    Wm, lm = _rows_to_frames(W, lik, index, labels)
    video = _find_video(project, cfg, folder.name)
    machine = _machine_file(project, video, folder.name)
    Wp: np.ndarray | None = None
    lp: np.ndarray | None = None
    if machine is not None:
        W2, l2, names2, index2 = read_dlc_csv(machine)
        check_same_skeleton([names, names2], [labels, machine])
        Wp, lp = _rows_to_frames(W2, l2, index2, machine)
    return _View(names, video, Wm, lm, Wp, lp, labels)


def read_dlc_projects(projects: Sequence[str | os.PathLike]) -> MultiViewKeypoints:
    """Read one DeepLabCut project (its labeled-data folders are the views) or one per camera."""
    dirs = [Path(p) for p in projects]
    views: list[tuple[str, Path, dict, Path]] = []  # (view name, project, cfg, folder)
    cfgs = []
    for project in dirs:
        if not is_dlc_project(project):
            raise InputError(project, "not a DeepLabCut project (needs config.yaml and labeled-data/)")
        cfg = _config(project)
        cfgs.append(cfg)
        folders = sorted((f for f in (project / "labeled-data").iterdir() if f.is_dir()
                          and not f.name.endswith("_labeled")), key=lambda f: natural_key(f.name))
        if not folders:
            raise InputError(project / "labeled-data", "no labeled-data folders")
        order = cfg.get("mbw_views")  # the view order mbw wrote
        if isinstance(order, list) and sorted(map(str, order)) == sorted(f.name for f in folders):
            folders.sort(key=lambda f: [str(o) for o in order].index(f.name))
        if len(dirs) > 1 and len(folders) != 1:
            raise InputError(project / "labeled-data", f"{len(folders)} labeled videos: with one project per "
                             "camera each project must label one video")
        for f in folders:
            views.append((f.name if len(dirs) == 1 else project.name, project, cfg, f))
    if len(views) < 1:
        raise InputError(dirs[0], "no views")
    read = [_read_view(pr, cfg, f) for _, pr, cfg, f in views]
    names = check_same_skeleton([r.names for r in read], [r.labels for r in read])
    n = max(max(len(r.W), len(r.W_pred) if r.W_pred is not None else 0) for r in read)
    v, p = len(read), len(names)
    W = np.full((n, v, p, 2), np.nan, np.float32)
    lik = np.full((n, v, p), np.nan, np.float32)
    manual = np.zeros((n, v), bool)
    for k, r in enumerate(read):
        if r.W_pred is not None and r.lik_pred is not None:
            W[:len(r.W_pred), k], lik[:len(r.W_pred), k] = r.W_pred, r.lik_pred
        m = np.any(np.all(np.isfinite(r.W), axis=-1), axis=-1)
        W[:len(r.W), k][m], lik[:len(r.W), k][m] = r.W[m], r.lik[m]
        manual[:len(r.W), k] = m
    cfg = cfgs[0]
    bones: list[tuple[int, int]] = []
    for pair in cfg.get("skeleton") or []:
        if isinstance(pair, list | tuple) and len(pair) == 2 and all(x in names for x in pair):
            bones.append((names.index(pair[0]), names.index(pair[1])))
    skeleton = Skeleton(names=tuple(names), bones=tuple(bones), pairs=tuple(infer_pairs(cfg, names)))
    return MultiViewKeypoints(view_names=[nm for nm, *_ in views], W=W, skeleton=skeleton, manual=manual,
                              likelihood=lik, videos=[r.video for r in read],
                              source=", ".join(str(r.labels) for r in read))


def infer_pairs(cfg: dict, names: list[str]) -> list[tuple[int, int]]:
    """Left/right pairs: mbw's own ``mbw_pairs`` key, else inferred from the joint names
    (:func:`mbw.skeleton.pairs_from_names`)."""
    saved = cfg.get("mbw_pairs")
    if isinstance(saved, list):
        return [(names.index(a), names.index(b)) for a, b in saved if a in names and b in names]
    return pairs_from_names(names)


def write_dlc_project(kp: MultiViewKeypoints, out: str | os.PathLike) -> Path:
    """Write ``kp`` as a DeepLabCut project folder ``out`` (see module docstring)."""
    out = Path(out)
    names = list(kp.skeleton.names)
    try:
        import pandas  # noqa: F401
        import tables  # noqa: F401

        h5 = True
    except ImportError:
        h5 = False
    video_sets = {}
    for k, view in enumerate(kp.view_names):
        folder = out / "labeled-data" / view
        folder.mkdir(parents=True, exist_ok=True)
        rows = np.flatnonzero(kp.manual[:, k])
        index = [f"labeled-data/{view}/img{int(i) + kp.offsets[k]:05d}.png" for i in rows]
        write_dlc_csv(folder / f"CollectedData_{SCORER}.csv", kp.W[rows, k], kp.likelihood[rows, k], names,
                      SCORER, index)
        if h5:
            write_dlc_h5(folder / f"CollectedData_{SCORER}.h5", kp.W[rows, k], kp.likelihood[rows, k], names,
                         SCORER, index)
        _write_frames(kp.videos[k], [int(i) + kp.offsets[k] for i in rows], folder)
        (out / "videos").mkdir(exist_ok=True)
        every = [int(i) + kp.offsets[k] for i in range(kp.num_frames)]
        write_dlc_csv(out / "videos" / f"{view}DLC_{SCORER}.csv", kp.W[:, k], kp.likelihood[:, k], names, SCORER, every)
        if h5:
            write_dlc_h5(out / "videos" / f"{view}DLC_{SCORER}.h5", kp.W[:, k], kp.likelihood[:, k], names,
                         SCORER, every)
        video = kp.videos[k]
        if video is not None:
            video_sets[str(Path(video).resolve())] = {"crop": "0, 0, 0, 0"}
    cfg = {
        "Task": "mbw", "scorer": SCORER, "date": "", "multianimalproject": False,
        "project_path": str(out.resolve()), "video_sets": video_sets, "bodyparts": names,
        "skeleton": [[names[a], names[b]] for a, b in kp.skeleton.bones],
        "mbw_pairs": [[names[a], names[b]] for a, b in kp.skeleton.pairs],
        "mbw_views": list(kp.view_names),
        "mbw_videos": {view: str(Path(v).resolve()) for view, v in zip(kp.view_names, kp.videos, strict=True)
                       if v is not None},
    }
    write_text_atomic(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    return out


def _write_frames(video: Path | None, frames: list[int], folder: Path) -> None:
    """The labeled frames as ``img<frame:05d>.png`` (DeepLabCut shows labels on these images)."""
    import cv2

    from mbw.io.atomic import write_bytes_atomic
    from mbw.io.frames import open_source

    if video is None or not Path(video).exists():
        return
    src = open_source(video)
    for f in frames:
        if f < len(src):
            ok, png = cv2.imencode(".png", cv2.cvtColor(src[f], cv2.COLOR_RGB2BGR))
            if ok:
                write_bytes_atomic(folder / f"img{f:05d}.png", png.tobytes())


def read_dlc_files(labels: Sequence[str | os.PathLike], videos: Sequence[str | os.PathLike]) -> MultiViewKeypoints:
    """One DeepLabCut labels file (CSV or .h5) per view and one video or frame folder per view."""
    files: list[Path] = [Path(p) for p in labels]
    views: list[Path | None] = [Path(p) for p in videos]
    if len(files) != len(views):
        raise InputError(files[0], f"{len(files)} label files but {len(views)} videos: give one of each per view")
    read = [read_dlc_csv(p) for p in files]
    names = check_same_skeleton([r[2] for r in read], files)
    placed = [_rows_to_frames(r[0], r[1], r[3], p) for r, p in zip(read, files, strict=True)]
    n = max(len(w) for w, _ in placed)
    W = np.full((n, len(files), len(names), 2), np.nan, np.float32)
    lik = np.full((n, len(files), len(names)), np.nan, np.float32)
    for k, (w, lk) in enumerate(placed):
        W[:len(w), k], lik[:len(w), k] = w, lk
    stems = [Path(p).stem for p in videos]
    view_names = stems if len(set(stems)) == len(stems) else [f"CAM_{k + 1}" for k in range(len(views))]
    return MultiViewKeypoints(view_names=view_names, W=W, skeleton=Skeleton(names=tuple(names),
                              pairs=tuple(infer_pairs({}, names))), likelihood=lik, videos=views,
                              source=", ".join(map(str, files)))

