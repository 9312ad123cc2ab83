"""SLEAP ``.slp`` (and NWB through the same objects): read and write with ``sleap-io``.

``sleap-io`` is the optional ``io`` extra (``pip install 'mbw[io]'``). A file's videos are mbw's
views: one file with several videos, or one file per view with one video each. User instances
are manual labels; predicted instances are the other samples, with their per-point scores as
likelihood. mbw labels one animal: a frame with two user (or, without a user instance, two
predicted) instances is refused.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import atomic_path
from mbw.io.interchange import MultiViewKeypoints, check_same_skeleton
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
        return sio.load_slp(str(path), open_videos=False)
    except Exception as exc:  # noqa: BLE001 - h5py/hdmf raise many types for a damaged file
        raise InputError(path, f"not a readable {kind.upper()} file ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:160]})") from None


def _video_path(video, path: Path) -> Path | None:
    """The video file (or frame folder, for an image sequence) of a sleap-io Video."""
    name = video.filename
    if isinstance(name, list | tuple):
        parents = {str(Path(f).parent) for f in name}
        if not name or len(parents) != 1:
            return None
        name = parents.pop()
    p = Path(str(name))
    if not p.is_absolute():
        p = path.parent / p
    return p if p.exists() else None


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


def _read_one(path: Path, kind: str) -> tuple[Skeleton, list[str], list[Path | None],
                                               list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Skeleton, view names, videos and per view (W (n, P, 2), likelihood (n, P), manual (n,))."""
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
                raise InputError(path, f"frame {lf.frame_idx} of {Path(str(videos[k].filename)).name} has "
                                 f"{len(chosen)} instances: multi-animal files are not supported yet")
            if not chosen:
                continue
            inst = chosen[0]
            xy = np.asarray(inst.numpy(), np.float64).reshape(-1, 2)
            if xy.shape[0] != p:
                raise InputError(path, f"frame {lf.frame_idx}: instance has {xy.shape[0]} points, skeleton {p}")
            if users:
                lik = np.where(np.isfinite(xy).all(-1), 1.0, np.nan)
            else:
                sc = np.asarray(inst.numpy(scores=True), np.float64)
                lik = np.where(np.isfinite(xy).all(-1), sc[:, -1], np.nan)
            f = int(lf.frame_idx)
            if f < 0:
                raise InputError(path, f"negative frame index {f}")
            per_video[k][f] = (xy, lik, bool(users))
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - malformed records inside a readable file
        raise InputError(path, f"malformed {kind.upper()} file ({type(exc).__name__}: {exc})") from None
    out = []
    for k in range(len(videos)):
        d = per_video[k]
        n = 1 + max(d, default=-1)
        W = np.full((n, p, 2), np.nan, np.float32)
        lik = np.full((n, p), np.nan, np.float32)
        manual = np.zeros(n, bool)
        for f, (xy, lk, user) in d.items():
            W[f], lik[f], manual[f] = xy, lk, user
        out.append((W, lik, manual))
    stems = [Path(str(v.filename if not isinstance(v.filename, list) else Path(v.filename[0]).parent)).stem
             for v in videos]
    names = stems if len(set(stems)) == len(stems) else [f"CAM_{k + 1}" for k in range(len(videos))]
    saved = (getattr(labels, "provenance", None) or {}).get("mbw_views")
    if isinstance(saved, list | tuple) and len(saved) == len(videos) and len(set(map(str, saved))) == len(saved):
        names = [str(s) for s in saved]  # the view names mbw wrote
    return skeleton, names, [_video_path(v, path) for v in videos], out


def read_sleap(paths: Sequence[str | os.PathLike], kind: str = "slp") -> MultiViewKeypoints:
    """Read one ``.slp`` (``kind="nwb"``: ``.nwb``) file with a video per view, or one file per view.

    Views must share the skeleton (else an InputError names the file that differs).
    """
    files = [Path(p) for p in paths]
    if not files:
        raise ValueError("read_sleap needs at least one file")
    skels: list[Skeleton] = []
    names: list[str] = []
    videos: list[Path | None] = []
    data: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for path in files:
        sk, nm, vd, dt = _read_one(path, kind)
        if len(files) > 1 and len(nm) != 1:
            raise InputError(path, f"has {len(nm)} videos: give one file with every view, or one file per view")
        skels.append(sk)
        names += nm if len(files) == 1 else [path.stem]
        videos += vd
        data += dt
    check_same_skeleton([list(s.names) for s in skels], files)
    n = max(len(d[0]) for d in data)
    from mbw.io.frames import open_source

    for video in videos:  # the frame count is the video's, where it is at hand
        if video is not None:
            n = max(n, len(open_source(video)))
    p = skels[0].num_joints

    def pad(a: np.ndarray, fill) -> np.ndarray:
        return np.concatenate([a, np.full((n - len(a), *a.shape[1:]), fill, a.dtype)])

    W = np.stack([pad(d[0], np.nan) for d in data], 1)
    lik = np.stack([pad(d[1], np.nan) for d in data], 1)
    manual = np.stack([pad(d[2], False) for d in data], 1)
    assert W.shape[2] == p
    if len(set(names)) != len(names):
        names = [f"CAM_{k + 1}" for k in range(len(names))]
    return MultiViewKeypoints(view_names=names, W=W, skeleton=skels[0], manual=manual, likelihood=lik,
                              videos=videos, source=", ".join(str(p) for p in files))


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

