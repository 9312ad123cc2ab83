"""DeepLabCut projects: import their manual labels and network predictions as views, export mbw's.

A project is a folder with ``config.yaml`` and ``labeled-data/<video>/CollectedData_<scorer>.csv``
(or ``.h5``): human labels, read as manual samples; with several ``CollectedData_*`` files in a
folder, the one of the config's ``scorer`` is read, as DeepLabCut does. Its views are either its
``labeled-data`` folders (one project whose videos are named by camera) or the projects
themselves (one project per camera, each with one video). A view's video is the ``video_sets``
entry of the config with the folder's name as its stem, else ``videos/<name>.*`` in the project.
A network's output (``<video>DLC_<network>.csv|h5``, beside the video or in ``videos/``) holds
predictions: they become the non-manual samples (candidates), with their likelihood. A project
without labeled frames, or a plain folder of videos and their ``*DLC_*`` outputs, imports as
predictions alone (see :func:`read_dlc_predictions`).

:func:`write_dlc_project` writes mbw's labels as such a project: ``config.yaml`` with only the
keys DeepLabCut's own loader accepts (:data:`DLC_CONFIG_KEYS`), mbw's extras (left/right pairs,
view order, videos) in ``mbw.json`` beside it, the manual labels in
``labeled-data/<view>/CollectedData_mbw.csv`` (and ``.h5`` with pandas + PyTables; ``x, y`` only,
as DeepLabCut writes human labels), the labeled frames as ``img<frame>.png`` beside them, and
every frame with its likelihood in ``videos/<view>DLC_mbw.csv`` (and ``.h5``).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from mbw.errors import InputError
from mbw.io.atomic import write_text_atomic
from mbw.io.dlc import frame_number, read_dlc_csv, write_dlc_csv, write_dlc_h5
from mbw.io.frames import IMAGE_SUFFIXES, VIDEO_SUFFIXES
from mbw.io.interchange import MultiViewKeypoints, check_same_skeleton
from mbw.io.zoo import natural_key
from mbw.skeleton import Skeleton, pairs_from_names

SCORER = "mbw"
SIDE_FILE = "mbw.json"  # mbw's extras beside config.yaml (DeepLabCut refuses unknown config keys)

#: The top-level keys DeepLabCut 3.0.2's project config accepts: the fields of ``ProjectConfig``
#: (``deeplabcut/core/config/project_config.py``, a pydantic model with ``extra="forbid"``), its
#: base's ``config_version`` (``DLCVersionedConfig``, ``core/config/base_config.py``) and the
#: aliases ``with_identity`` and ``unique_bodyparts``. Any other key makes DeepLabCut refuse the
#: file. ``tests/io/test_dlc_project.py`` compares this list with an installed ``deeplabcut``.
DLC_CONFIG_KEYS = frozenset({
    "Task", "scorer", "date", "multianimalproject", "identity", "project_path", "pose_config_path",
    "engine", "video_sets", "bodyparts", "individuals", "uniquebodyparts", "multianimalbodyparts",
    "start", "stop", "numframes2pick", "skeleton", "skeleton_color", "pcutoff", "dotsize", "alphavalue",
    "colormap", "TrainingFraction", "iteration", "default_net_type", "default_augmenter",
    "default_track_method", "snapshotindex", "detector_snapshotindex", "batch_size", "detector_batch_size",
    "cropping", "x1", "x2", "y1", "y2", "corner2move2", "move2corner", "SuperAnimalConversionTables",
    "resnet", "croppedtraining", "config_version", "with_identity", "unique_bodyparts",
})


def _note(message: str) -> None:
    print(f"mbw: {message}", file=sys.stderr)


def is_dlc_project(path: Path) -> bool:
    """config.yaml and labeled-data/, or (a project not labeled yet) network outputs in videos/."""
    return path.is_dir() and (path / "config.yaml").is_file() and (
        (path / "labeled-data").is_dir() or bool(prediction_files(path / "videos")))


def is_prediction_file(path: Path) -> bool:
    """A DeepLabCut network output (``<video>DLC_<network>...``), not human labels
    (``CollectedData_<scorer>``)."""
    return "DLC_" in path.name and not path.name.startswith("CollectedData_")


def prediction_files(folder: Path) -> list[Path]:
    """The network outputs in ``folder`` (``*DLC_*.csv`` and ``.h5``, multi-animal tracklet
    files ``_el``/``_bx``/``_sk`` left out); a CSV and its ``.h5`` twin count once (the CSV)."""
    if not folder.is_dir():
        return []
    found: dict[str, Path] = {}
    for f in sorted(folder.iterdir(), key=lambda f: (f.suffix.lower() != ".csv", natural_key(f.name))):
        if f.is_file() and f.suffix.lower() in (".csv", ".h5") and is_prediction_file(f) and _video_stems(f) \
                and not f.stem.endswith(("_el", "_bx", "_sk")):
            found.setdefault(f.stem, f)
    return sorted(found.values(), key=lambda f: natural_key(f.name))


def _video_stems(path: Path) -> list[str]:
    """The video stems a network output's name can start with (its name up to a ``DLC_``)."""
    name = path.stem
    return [name[:i] for i in range(len(name)) if name.startswith("DLC_", i) and i > 0]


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


def _extras(project: Path, cfg: dict) -> dict:
    """mbw's extras of a project it wrote: ``pairs``, ``views``, ``videos`` from ``mbw.json``
    (else from the ``mbw_*`` keys of the project's config.yaml), else {}."""
    path = project / SIDE_FILE
    if path.is_file():
        from mbw.io.jsonfile import read_json

        doc = read_json(path)
        if not isinstance(doc, dict):
            raise InputError(path, "not mbw's project extras (expected a JSON object)")
        return doc
    return {k[4:]: cfg[k] for k in ("mbw_pairs", "mbw_views", "mbw_videos") if k in cfg}


def _labels_file(folder: Path, cfg: dict) -> Path:
    """The folder's ``CollectedData_<scorer>`` (CSV, else ``.h5``), ``scorer`` from the config;
    the only one when the config names no scorer (or none of its files); several without one
    of the scorer's is an InputError naming them."""
    files = sorted(folder.glob("CollectedData_*.csv")) + sorted(folder.glob("CollectedData_*.h5"))
    if not files:
        raise InputError(folder, "no CollectedData_<scorer>.csv or .h5 in this labeled-data folder")
    scorer = cfg.get("scorer")
    mine = [f for f in files if scorer and f.stem == f"CollectedData_{scorer}"]
    stems = sorted({f.stem for f in files})
    if mine:
        if len(stems) > 1:
            _note(f"{folder}: read {mine[0].name} (the project's scorer {scorer!r}); left out "
                  + ", ".join(s for s in stems if s != mine[0].stem))
        return mine[0]
    if len(stems) > 1:
        why = f"none is the config's scorer {scorer!r}" if scorer else "the config names no scorer"
        raise InputError(folder, f"{len(stems)} labels files ({', '.join(stems)}) and {why}: set 'scorer' in "
                         "config.yaml to the one to read")
    return files[0]


def _find_video(project: Path, cfg: dict, extras: dict, name: str) -> Path | None:
    mine = extras.get("videos")  # written by mbw: view name -> video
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
    frames = project / "videos" / name  # the video as a folder of its frames
    return frames if frames.is_dir() and _has_images(frames) else None


def _machine_file(project: Path, video: Path | None, name: str) -> Path | None:
    """The network output of one view: ``<name>DLC_*`` (or ``<video stem>DLC_*``) in the project's
    ``videos/`` or beside the video; several different ones are an InputError naming them."""
    places = [project / "videos"] + ([video.parent] if video is not None else [])
    stems = {name} | ({video.stem} if video is not None else set())
    for d in places:
        found = [f for f in prediction_files(d) if stems & set(_video_stems(f))]
        if len(found) > 1:
            raise InputError(d, f"{len(found)} network outputs for {name} ({', '.join(f.name for f in found)}): "
                             "keep one (or give the files with --videos)")
        if found:
            return found[0]
    return None


def _frame_positions(folder: Path) -> dict[int, int] | None:
    """Frame number in the file name -> position, for a frame folder whose image names each
    carry a distinct number (``img005.png`` is frame 5); None otherwise."""
    from mbw.io.frames import ImageFolderSource

    files = ImageFolderSource(folder).files
    pos: dict[int, int] = {}
    for i, f in enumerate(files):
        try:
            number = frame_number(f.name, str(folder))
        except InputError:
            return None
        if number in pos:
            return None
        pos[number] = i
    return pos


def _rows_to_frames(W: np.ndarray, lik: np.ndarray, index: list[str], path: Path,
                    folder: Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Place the rows of one labels file by frame number: (n, P, 2) and (n, P).

    With ``folder`` (the view's frames are a folder of images, e.g. a ``labeled-data`` folder
    given as its video) a row lands on its own image: the one of the same name, else the one
    whose name has the row's frame number (``img005.png`` for frame 5), wherever it is in the
    folder; a row without an image there is an InputError naming both.
    """
    frames = [frame_number(i, str(path)) for i in index]
    if folder is not None and folder.is_dir():
        from mbw.io.frames import ImageFolderSource

        by_name = {f.name: k for k, f in enumerate(ImageFolderSource(folder).files)}
        names = [str(i).replace("\\", "/").split("/")[-1] for i in index]
        pos = _frame_positions(folder)
        if index and all(nm in by_name for nm in names):
            frames = [by_name[nm] for nm in names]
        elif pos is not None:
            lost = [(i, f) for i, f in zip(index, frames, strict=True) if f not in pos]
            if lost:
                raise InputError(path, f"row {lost[0][0]}: {folder} has no image of frame {lost[0][1]} "
                                 f"(its images are numbered {min(pos)} to {max(pos)})")
            frames = [pos[f] for f in frames]
    n = 1 + max(frames, default=-1)
    Wf = np.full((n, *W.shape[1:]), np.nan, np.float32)
    lf = np.full((n, W.shape[1]), np.nan, np.float32)
    for row, f in enumerate(frames):
        Wf[f], lf[f] = W[row], lik[row]
    return Wf, lf


def _check_folders_align(videos: Sequence[Path | None]) -> None:
    """Views that are numbered frame folders must hold the same frames at the same positions
    (sample ``i`` is one instant in every view); else an InputError naming the first difference."""
    numbered = [(v, sorted(pos)) for v in videos if v is not None and v.is_dir()
                and (pos := _frame_positions(v)) is not None]
    for v, numbers in numbered[1:]:
        v0, numbers0 = numbered[0]
        for i, (a, b) in enumerate(zip(numbers, numbers0)):
            if a != b:
                raise InputError(v, f"image {i + 1} is frame {a} but image {i + 1} of {v0} is frame {b}: the "
                                 "views' frame folders must hold the same frames")


@dataclass
class _View:
    """One view: joint names, video, manual labels (n, P, 2) and likelihood (n, P) (empty when
    it has none), predictions (m, P, 2) and likelihood (m, P) when there are any, the files read."""

    names: list[str]
    video: Path | None
    W: np.ndarray
    lik: np.ndarray
    W_pred: np.ndarray | None
    lik_pred: np.ndarray | None
    files: list[Path]


def _read_view(project: Path, cfg: dict, extras: dict, key: str, folder: Path | None,
               machine: Path | None) -> _View:
    """A view from its labeled-data ``folder`` (its network output found by name) or, for a
    view of predictions alone, from the network output ``machine``."""
    video = _find_video(project, cfg, extras, key)
    files: list[Path] = []
    names: list[str] | None = None
    Wm = np.zeros((0, 0, 2), np.float32)
    lm = np.zeros((0, 0), np.float32)
    if folder is not None:
        labels = _labels_file(folder, cfg)
        W, lik, names, index = read_dlc_csv(labels)
        Wm, lm = _rows_to_frames(W, lik, index, labels)
        files.append(labels)
        machine = _machine_file(project, video, key)
    Wp: np.ndarray | None = None
    lp: np.ndarray | None = None
    if machine is not None:
        W2, l2, names2, index2 = read_dlc_csv(machine)
        if names is not None:
            check_same_skeleton([names, names2], [files[0], machine])
        names = names2
        Wp, lp = _rows_to_frames(W2, l2, index2, machine)
        files.append(machine)
    assert names is not None
    return _View(names, video, Wm, lm, Wp, lp, files)


def _merge(views: list[_View], view_names: list[str], skeleton_of) -> MultiViewKeypoints:
    """Views into one MultiViewKeypoints: manual labels where a person labeled, predictions
    (non-manual, with their likelihood) elsewhere."""
    names = check_same_skeleton([r.names for r in views], [r.files[0] for r in views])
    n = max(max(len(r.W), len(r.W_pred) if r.W_pred is not None else 0) for r in views)
    v, p = len(views), len(names)
    W = np.full((n, v, p, 2), np.nan, np.float32)
    lik = np.full((n, v, p), np.nan, np.float32)
    manual = np.zeros((n, v), bool)
    for k, r in enumerate(views):
        if r.W_pred is not None and r.lik_pred is not None:
            W[:len(r.W_pred), k], lik[:len(r.W_pred), k] = r.W_pred, r.lik_pred
        if r.W.size:
            m = np.any(np.all(np.isfinite(r.W), axis=-1), axis=-1)
            W[:len(r.W), k][m], lik[:len(r.W), k][m] = r.W[m], r.lik[m]
            manual[:len(r.W), k] = m
    return MultiViewKeypoints(view_names=view_names, W=W, skeleton=skeleton_of(names), manual=manual,
                              likelihood=lik, videos=[r.video for r in views],
                              source=", ".join(str(f) for r in views for f in r.files))


def read_dlc_projects(projects: Sequence[str | os.PathLike]) -> MultiViewKeypoints:
    """Read one DeepLabCut project (its labeled-data folders are the views) or one per camera.
    A project without labeled frames gives its network outputs (``videos/*DLC_*``) as views."""
    dirs = [Path(p) for p in projects]
    views: list[tuple[str, Path, dict, dict, str, Path | None, Path | None]] = []
    cfgs: list[tuple[dict, dict]] = []
    for project in dirs:
        if not is_dlc_project(project):
            raise InputError(project, "not a DeepLabCut project (needs config.yaml and labeled-data/ or videos/)")
        cfg = _config(project)
        extras = _extras(project, cfg)
        cfgs.append((cfg, extras))
        labeled = project / "labeled-data"
        folders = sorted((f for f in labeled.iterdir() if f.is_dir() and not f.name.endswith("_labeled")),
                         key=lambda f: natural_key(f.name)) if labeled.is_dir() else []
        order = extras.get("views")  # the view order mbw wrote
        if isinstance(order, list) and sorted(map(str, order)) == sorted(f.name for f in folders):
            folders.sort(key=lambda f: [str(o) for o in order].index(f.name))
        found: list[tuple[str, Path | None, Path | None]] = [(f.name, f, None) for f in folders]
        if not folders:
            preds = prediction_files(project / "videos")
            if not preds:
                raise InputError(project, "no labeled-data folders and no network outputs (videos/*DLC_*.csv or .h5)")
            _note(f"{project}: no labeled frames; reading the network outputs in videos/ as predictions")
            found = [(_stem_of(f, project, cfg, extras), None, f) for f in preds]
        if len(dirs) > 1 and len(found) != 1:
            raise InputError(labeled if folders else project / "videos", f"{len(found)} labeled videos: with one "
                             "project per camera each project must label one video")
        for key, folder, machine in found:
            views.append((key if len(dirs) == 1 else project.name, project, cfg, extras, key, folder, machine))
    read = [_read_view(pr, cfg, ex, key, f, m) for _, pr, cfg, ex, key, f, m in views]
    cfg, extras = cfgs[0]

    def skeleton_of(names: list[str]) -> Skeleton:
        bones: list[tuple[int, int]] = []
        for pair in cfg.get("skeleton") or []:
            if isinstance(pair, list | tuple) and len(pair) == 2 and all(x in names for x in pair):
                bones.append((names.index(pair[0]), names.index(pair[1])))
        return Skeleton(names=tuple(names), bones=tuple(bones), pairs=tuple(infer_pairs(extras, names)))

    return _merge(read, [nm for nm, *_ in views], skeleton_of)


def _stem_of(pred: Path, project: Path, cfg: dict, extras: dict) -> str:
    """The video stem a network output is named after: the one whose video is found, else the
    longest name before a ``DLC_``."""
    stems = _video_stems(pred)
    for stem in stems:
        if _find_video(project, cfg, extras, stem) is not None:
            return stem
    return stems[-1]


def read_dlc_predictions(folder: str | os.PathLike) -> MultiViewKeypoints:
    """A folder of videos and their DeepLabCut network outputs (``<video>DLC_<network>.csv|h5``,
    as ``deeplabcut.analyze_videos`` leaves them), one view per output: predictions alone, no
    manual labels (for ``mbw lift``; ``mbw fit`` needs manual labels)."""
    folder = Path(folder)
    preds = prediction_files(folder)
    if not preds:
        raise InputError(folder, "no DeepLabCut network outputs (*DLC_*.csv or .h5) in this folder")
    videos: dict[str, dict[str, str]] = {str(f): {} for f in sorted(folder.iterdir())
                                         if f.suffix.lower() in VIDEO_SUFFIXES or (f.is_dir() and _has_images(f))}
    cfg = {"video_sets": videos}  # what a project's config.yaml says of its videos
    keys = [_stem_of(f, folder, cfg, {}) for f in preds]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise InputError(folder, f"several network outputs for {dup} ("
                         + ", ".join(f.name for f, k in zip(preds, keys, strict=True) if k == dup)
                         + "): keep one per video")
    read = [_read_view(folder, cfg, {}, k, None, f) for k, f in zip(keys, preds, strict=True)]
    _note(f"{folder}: {len(preds)} network outputs read as predictions (no manual labels)")
    return _merge(read, keys, lambda names: Skeleton(names=tuple(names), pairs=tuple(pairs_from_names(names))))


def _has_images(folder: Path) -> bool:
    return any(p.suffix.lower() in IMAGE_SUFFIXES for p in folder.iterdir())


def infer_pairs(extras: dict, names: list[str]) -> list[tuple[int, int]]:
    """Left/right pairs: mbw's own (``pairs`` of :data:`SIDE_FILE`), else inferred from the joint
    names (:func:`mbw.skeleton.pairs_from_names`)."""
    saved = extras.get("pairs")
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
        for write, ext in [(write_dlc_csv, ".csv")] + ([(write_dlc_h5, ".h5")] if h5 else []):
            write(folder / f"CollectedData_{SCORER}{ext}", kp.W[rows, k], None, names, SCORER, index,
                  with_likelihood=False)
        size = _write_frames(kp.videos[k], [int(i) + kp.offsets[k] for i in rows], folder)
        (out / "videos").mkdir(exist_ok=True)
        every = [int(i) + kp.offsets[k] for i in range(kp.num_frames)]
        write_dlc_csv(out / "videos" / f"{view}DLC_{SCORER}.csv", kp.W[:, k], kp.likelihood[:, k], names, SCORER, every)
        if h5:
            write_dlc_h5(out / "videos" / f"{view}DLC_{SCORER}.h5", kp.W[:, k], kp.likelihood[:, k], names,
                         SCORER, every)
        video = kp.videos[k]
        if video is not None:  # DeepLabCut's own entry: the crop is the whole frame
            video_sets[str(Path(video).resolve())] = {} if size is None else {"crop": f"0, {size[0]}, 0, {size[1]}"}
    cfg = {
        "Task": "mbw", "scorer": SCORER, "date": "", "multianimalproject": False,
        "project_path": str(out.resolve()), "video_sets": video_sets, "bodyparts": names,
        "skeleton": [[names[a], names[b]] for a, b in kp.skeleton.bones],
    }
    assert set(cfg) <= DLC_CONFIG_KEYS
    extras = {
        "pairs": [[names[a], names[b]] for a, b in kp.skeleton.pairs],
        "views": list(kp.view_names),
        "videos": {view: str(Path(v).resolve()) for view, v in zip(kp.view_names, kp.videos, strict=True)
                   if v is not None},
    }
    write_text_atomic(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    write_text_atomic(out / SIDE_FILE, json.dumps(extras, indent=1) + "\n")
    return out


def _write_frames(video: Path | None, frames: list[int], folder: Path) -> tuple[int, int] | None:
    """The labeled frames as ``img<frame:05d>.png`` (DeepLabCut shows labels on these images);
    the video's (width, height), None when it cannot be opened."""
    import cv2

    from mbw.io.atomic import write_bytes_atomic
    from mbw.io.frames import open_source

    if video is None or not Path(video).exists():
        return None
    src = open_source(video)
    for f in frames:
        if f < len(src):
            ok, png = cv2.imencode(".png", cv2.cvtColor(src[f], cv2.COLOR_RGB2BGR))
            if ok:
                write_bytes_atomic(folder / f"img{f:05d}.png", png.tobytes())
    return src.size


def read_dlc_files(labels: Sequence[str | os.PathLike], videos: Sequence[str | os.PathLike]) -> MultiViewKeypoints:
    """One DeepLabCut file (CSV or .h5) per view and one video or frame folder per view.

    ``CollectedData_*`` files are human labels (manual samples); network outputs
    (``*DLC_*``, or any other file whose likelihood column holds values below 1) are predictions:
    candidates with their likelihood. Rows land on frames by the frame number of their image
    (a frame folder as the video: on the image of that number, see :func:`_rows_to_frames`).
    """
    files: list[Path] = [Path(p) for p in labels]
    views: list[Path | None] = [Path(p) for p in videos]
    if len(files) != len(views):
        raise InputError(files[0], f"{len(files)} label files but {len(views)} videos: give one of each per view")
    read = [read_dlc_csv(p) for p in files]
    names = check_same_skeleton([r[2] for r in read], files)
    _check_folders_align(views)
    placed = [_rows_to_frames(r[0], r[1], r[3], p, v) for r, p, v in zip(read, files, views, strict=True)]
    predicted = []
    for f, r in zip(files, read, strict=True):
        lik = r[1][np.isfinite(r[1])]
        guess = not f.name.startswith("CollectedData_") and bool(np.any(lik != 1.0))
        predicted.append(is_prediction_file(f) or guess)
        if predicted[-1]:
            _note(f"{f}: network output, read as predictions (candidates with their likelihood), not as labels")
    n = max(len(w) for w, _ in placed)
    W = np.full((n, len(files), len(names), 2), np.nan, np.float32)
    lik = np.full((n, len(files), len(names)), np.nan, np.float32)
    manual = np.zeros((n, len(files)), bool)
    for k, (w, lk) in enumerate(placed):
        W[:len(w), k], lik[:len(w), k] = w, lk
        manual[:len(w), k] = ~predicted[k] & np.isfinite(w).all(-1).any(-1)
    stems = [Path(p).stem for p in videos]
    view_names = stems if len(set(stems)) == len(stems) else [f"CAM_{k + 1}" for k in range(len(views))]
    return MultiViewKeypoints(view_names=view_names, W=W, skeleton=Skeleton(names=tuple(names),
                              pairs=tuple(infer_pairs({}, names))), manual=manual, likelihood=lik, videos=views,
                              source=", ".join(map(str, files)))
