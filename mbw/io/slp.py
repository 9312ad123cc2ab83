"""SLEAP ``.slp`` (and NWB through the same objects): read and write with ``sleap-io``.

``sleap-io`` is the optional ``io`` extra (``pip install 'mbw[io]'``). A file's videos are mbw's
views: one file with several videos, or one file per view with one video each. User instances
are manual labels; predicted instances are the other samples (candidates, never manual). mbw
labels one animal: a frame with two user (or, without a user instance, two predicted) instances
is refused.

Scores: a predicted point's score is the peak of its confidence map, which the network is
trained to make 1 at the joint; it is not a probability and can exceed 1 (1.1 is seen in real
files). mbw keeps it as ``score`` (``source_score`` in an imported folder) and uses
``likelihood = min(max(score, 0), 1)``, so that a cutoff such as ``mbw sync --pcutoff`` reads
it on the [0, 1] scale; a point without a score has no likelihood (NaN).

Videos are found as sleap-io finds them (``load_slp(open_videos=True)``: the stored path, else
the file of the same name beside the ``.slp``); a frame folder (image list) and the original
video of a ``.pkg.slp`` by the same rule. A ``.pkg.slp`` whose original video is not at hand
gives its embedded images (:class:`~mbw.io.interchange.EmbeddedFrames`): the labeled frames
alone, which must be the same frames in every view.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import atomic_path
from mbw.io.interchange import EmbeddedFrames, MultiViewKeypoints, check_same_skeleton
from mbw.skeleton import Skeleton


def _sio(path: Path | None = None):
    try:
        import sleap_io
    except ImportError:
        raise InputError(path, "reading and writing SLEAP/NWB files needs sleap-io: pip install 'mbw[io]'") from None
    return sleap_io


def _load(path: Path, kind: str):
    sio = _sio(path)
    if not path.is_file():
        raise InputError(path, "file not found" if not path.exists() else f"expected a {kind} file, got a folder")
    try:
        if kind == "nwb":
            return sio.load_nwb(str(path))
        return sio.load_slp(str(path), open_videos=True)  # resolves moved videos as SLEAP does
    except Exception as exc:  # noqa: BLE001 - h5py/hdmf raise many types for a damaged file
        raise InputError(path, f"not a readable {kind.upper()} file ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:160]})") from None


def _found(stored: str, path: Path) -> Path | None:
    """sleap-io's rule for a moved file: the stored path (relative to the label file), else the
    file of the same name beside the label file."""
    p = Path(str(stored).replace("\\", "/"))
    for c in (p if p.is_absolute() else path.parent / p, path.parent / p.name):
        if c.exists():
            return c
    return None


def _video_path(video, path: Path) -> Path | None:
    """The video file (or frame folder, for an image sequence) of a sleap-io Video; for a
    ``.pkg.slp``'s embedded video, its original video when that is found."""
    name = video.filename
    if isinstance(name, list | tuple):
        parents = {str(Path(str(f).replace("\\", "/")).parent) for f in name}
        if not name or len(parents) != 1:
            return None
        return _found(parents.pop(), path)
    if _embedded(video):
        source = getattr(video, "source_video", None)
        if source is None or isinstance(source.filename, list) or str(source.filename).endswith(".slp"):
            return None  # no original video (or a package made from a package)
        return _found(source.filename, path)
    return _found(str(name), path)


def _embedded(video) -> bool:
    return bool(getattr(getattr(video, "backend", None), "has_embedded_images", False))


def _embedded_frame(video, frame: int) -> np.ndarray:
    """One image stored in the label file, (H, W, 3) uint8 RGB."""
    return np.asarray(video[frame])


def _stored(video) -> str:
    """The video path as the file names it (its original, for embedded images)."""
    if _embedded(video) and getattr(video, "source_video", None) is not None:
        video = video.source_video
    name = video.filename
    return str(Path(str(name[0])).parent) if isinstance(name, list | tuple) and name else str(name)


def _skeleton(labels, path: Path) -> Skeleton:
    if len(labels.skeletons) != 1:
        raise InputError(path, f"expected one skeleton, found {len(labels.skeletons)} (several animals or "
                         "categories are not supported)")
    sk = labels.skeletons[0]
    names = [n.name for n in sk.nodes]
    try:
        return Skeleton(names=tuple(names), bones=tuple(tuple(e) for e in sk.edge_inds),
                        pairs=tuple(tuple(s) for s in sk.symmetry_inds))
    except ValueError as exc:
        raise InputError(path, f"invalid skeleton ({exc})") from None


@dataclass
class _SlpView:
    """One video of a label file: its file (None when not found), the path the file stores, the
    samples by frame number (xy (P, 2), likelihood (P,), raw score (P,), user instance) and its
    embedded images (a ``.pkg.slp``)."""

    video: Path | None
    stored: str
    samples: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, bool]]
    embedded: EmbeddedFrames | None


def _read_one(path: Path, kind: str) -> tuple[Skeleton, list[str], list[_SlpView]]:
    """Skeleton, view names and the views of one file."""
    labels = _load(path, kind)
    skeleton = _skeleton(labels, path)
    p = skeleton.num_joints
    videos = list(labels.videos)
    if not videos:
        raise InputError(path, "the file has no videos")
    per_video: dict[int, dict[int, tuple]] = {k: {} for k in range(len(videos))}
    vid_index = {id(v): k for k, v in enumerate(videos)}
    try:
        frames = list(labels.labeled_frames)
        for lf in frames:
            k = vid_index.get(id(lf.video))
            if k is None:
                raise InputError(path, f"frame {lf.frame_idx} refers to a video not in the file")
            users, preds = list(lf.user_instances), list(lf.predicted_instances)
            chosen = users or preds
            if len(chosen) > 1:
                raise InputError(path, f"frame {lf.frame_idx} of {Path(_stored(videos[k])).name} has "
                                 f"{len(chosen)} instances: multi-animal files are not supported yet")
            if not chosen:
                continue
            inst = chosen[0]
            xy = np.asarray(inst.numpy(), np.float64).reshape(-1, 2)
            if xy.shape[0] != p:
                raise InputError(path, f"frame {lf.frame_idx}: instance has {xy.shape[0]} points, skeleton {p}")
            present = np.isfinite(xy).all(-1)
            if users:
                score = np.full(p, np.nan)
                lik = np.where(present, 1.0, np.nan)
            else:
                score = np.where(present, np.asarray(inst.numpy(scores=True), np.float64)[:, -1], np.nan)
                lik = np.clip(score, 0.0, 1.0)  # see the module docstring
            f = int(lf.frame_idx)
            if f < 0:
                raise InputError(path, f"negative frame index {f}")
            per_video[k][f] = (xy, lik, score, bool(users))
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - malformed records inside a readable file
        raise InputError(path, f"malformed {kind.upper()} file ({type(exc).__name__}: {exc})") from None
    stems = [Path(_stored(v)).stem for v in videos]
    names = stems if len(set(stems)) == len(stems) else [f"CAM_{k + 1}" for k in range(len(videos))]
    saved = (getattr(labels, "provenance", None) or {}).get("mbw_views")
    if isinstance(saved, list | tuple) and len(saved) == len(videos) and len(set(map(str, saved))) == len(saved):
        names = [str(s) for s in saved]  # the view names mbw wrote
    views = []
    for k, v in enumerate(videos):
        inside = None
        if _embedded(v):
            inside = EmbeddedFrames(frames=sorted(int(f) for f in v.backend.embedded_frame_inds),
                                    read=functools.partial(_embedded_frame, v))
        views.append(_SlpView(_video_path(v, path), _stored(v), per_video[k], inside))
    return skeleton, names, views


def read_sleap(paths: Sequence[str | os.PathLike], kind: str = "slp",
               videos: Sequence[str | os.PathLike] | None = None) -> MultiViewKeypoints:
    """Read one ``.slp`` (``kind="nwb"``: ``.nwb``) file with a video per view, or one file per view.

    Views must share the skeleton (else an InputError names the file that differs). ``videos``
    (one per view) replace the ones the files name. Without them, views whose video is not
    found but whose images are embedded (a ``.pkg.slp``) are placed on those images: sample
    ``i`` is the ``i``-th embedded frame; every such view must embed the same frames.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise ValueError("read_sleap needs at least one file")
    skels: list[Skeleton] = []
    names: list[str] = []
    views: list[_SlpView] = []
    for path in files:
        sk, nm, vw = _read_one(path, kind)
        if len(files) > 1 and len(nm) != 1:
            raise InputError(path, f"has {len(nm)} videos: give one file with every view, or one file per view")
        skels.append(sk)
        names += nm if len(files) == 1 else [path.stem]
        views += vw
    check_same_skeleton([list(s.names) for s in skels], files)
    if videos is not None and len(videos) == len(views):
        for view, given in zip(views, videos, strict=True):
            view.video, view.embedded = Path(given), None
    inside = [k for k, view in enumerate(views) if view.video is None and view.embedded is not None]
    if inside and len(inside) != len(views):
        k, other = inside[0], next(j for j in range(len(views)) if j not in inside)
        raise InputError(files[0], f"view {names[k]} has only its embedded images ({views[k].stored} not found) "
                         f"but view {names[other]} has its video: give --videos, one per view")
    for k in inside:
        frames, first = views[k].embedded.frames, views[inside[0]].embedded.frames  # type: ignore[union-attr]
        if frames != first:
            f = sorted(set(frames) ^ set(first))[0]
            raise InputError(files[0], f"frame {f} is embedded in one view but not in another: views of embedded "
                             "images must hold the same frames (or give --videos)")
        at = {f: i for i, f in enumerate(frames)}
        kept = {at[f]: sample for f, sample in views[k].samples.items() if f in at}
        if len(kept) < len(views[k].samples):
            print(f"mbw: {files[0]}: view {names[k]}: {len(views[k].samples) - len(kept)} labeled frames have no "
                  "embedded image and are left out (give --videos to keep them)", file=sys.stderr)
        views[k].samples = kept
    from mbw.io.frames import open_source

    n = max((1 + max(view.samples, default=-1) for view in views), default=0)
    for view in views:  # the frame count is the video's, where it is at hand
        if view.video is not None:
            n = max(n, len(open_source(view.video)))
        elif view.embedded is not None:
            n = max(n, len(view.embedded.frames))
    p = skels[0].num_joints
    W = np.full((n, len(views), p, 2), np.nan, np.float32)
    lik = np.full((n, len(views), p), np.nan, np.float32)
    score = np.full((n, len(views), p), np.nan, np.float32)
    manual = np.zeros((n, len(views)), bool)
    for k, view in enumerate(views):
        for f, (xy, lk, sc, user) in view.samples.items():
            W[f, k], lik[f, k], score[f, k], manual[f, k] = xy, lk, sc, user
    if len(set(names)) != len(names):
        names = [f"CAM_{k + 1}" for k in range(len(names))]
    return MultiViewKeypoints(view_names=names, W=W, skeleton=skels[0], manual=manual, likelihood=lik,
                              videos=[view.video for view in views], source=", ".join(str(p) for p in files),
                              stored_videos=[view.stored for view in views],
                              score=score if np.isfinite(score).any() else None,
                              embedded=[view.embedded if view.video is None else None for view in views])


def to_sleap_labels(kp: MultiViewKeypoints):
    """A ``sleap_io.Labels``: a video per view, user instances for manual samples, predicted
    instances (per-point scores = likelihood, instance score = their mean) for the others."""
    sio = _sio()
    sk = sio.Skeleton(nodes=list(kp.skeleton.names), edges=[list(b) for b in kp.skeleton.bones],
                      symmetries=[list(p) for p in kp.skeleton.pairs], name="mbw")
    videos = []
    for k, video in enumerate(kp.videos):
        name = str(video) if video is not None else f"{kp.view_names[k]}.mp4"
        videos.append(sio.Video(filename=name, open_backend=False))
    frames = []
    present = kp.present
    for k in range(kp.num_views):
        off = kp.offsets[k]
        for i in np.flatnonzero(present[:, k].any(-1)):
            xy = kp.W[i, k].astype(np.float64)
            if kp.manual[i, k]:
                inst = sio.Instance.from_numpy(xy, skeleton=sk)
            else:
                sc = np.nan_to_num(kp.likelihood[i, k].astype(np.float64), nan=0.0)
                inst = sio.PredictedInstance.from_numpy(
                    xy, skeleton=sk, point_scores=sc, score=float(np.nanmean(kp.likelihood[i, k])))
            frames.append(sio.LabeledFrame(video=videos[k], frame_idx=int(i) + off, instances=[inst]))
    return sio.Labels(labeled_frames=frames, videos=videos, skeletons=[sk],
                      provenance={"mbw_views": list(kp.view_names)})


def write_slp(kp: MultiViewKeypoints, path: str | os.PathLike) -> Path:
    """Write ``kp`` as one ``.slp`` with a video per view, atomically."""
    sio = _sio()
    path = Path(path)
    with atomic_path(path) as tmp:
        side = tmp.with_suffix(".slp")  # sleap-io picks the format by the suffix
        try:
            sio.save_slp(to_sleap_labels(kp), str(side), embed=False)
            os.chmod(side, os.stat(tmp).st_mode)  # the mode atomic_path chose for the output
            os.replace(side, tmp)
        finally:
            if side.exists():
                side.unlink()
    return path

