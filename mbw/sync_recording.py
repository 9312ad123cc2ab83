"""Synchronizing a recording's views: the evidence :mod:`mbw.sync` (pure numpy) works on, read
from the files, and the choice between audio, 2D tracks and image motion (:func:`estimate`);
``mbw sync`` is its command.

Tracks come from an MBW-Zoo folder, its ``annot/`` or a run directory (``RUN/labels``, shifted
back to each view's own frame numbers by the offsets the run used: ``sources.json``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mbw.errors import InputError

AUDIO_RATE = 8000
#: frames of two views with >= 5 joints each that a lag must pair to be tried
MIN_TRACK_FRAMES = 20
#: machine labels less likely than this are left out of the tracks (DeepLabCut's default pcutoff)
PCUTOFF = 0.6


@dataclass
class Tracks:
    """2D keypoint tracks of each view, in the view's own frame numbers."""

    view_names: list[str]
    W: np.ndarray  # (N, V, P, 2) pixels, NaN where missing
    files: list[Path]  # per view: the file its tracks came from (named in messages)


def load_tracks(path: Path, root: Path | None = None, pcutoff: float = PCUTOFF) -> Tracks:
    """Tracks from an MBW-Zoo folder, its ``annot/`` or a run directory (``RUN/labels``): the
    manual label of a sample where it has one, else its ``W_Predictions`` without the joints
    whose ``likelihood`` (imported DeepLabCut/SLEAP scores, a run's) is below ``pcutoff``. A
    skeleton that differs from ``root``'s (``skeleton.json`` names, or the joint count of
    ``root/annot``) is an InputError naming the tracks file."""
    from mbw.io.zoo import KEY_LIKELIHOOD, load_zoo, view_files
    from mbw.run_dir import RunDir
    from mbw.skeleton import Skeleton

    path = Path(path)
    if not path.exists():
        raise InputError(path, "tracks not found (an MBW-Zoo folder, its annot/, or a run directory)")
    run = RunDir(path)
    is_run = run.is_finished()
    annot = run.labels if is_run else path / "annot" if (path / "annot").is_dir() else path
    files = view_files(annot)
    zoo = load_zoo(annot)
    W = zoo.W_gt.copy()
    if zoo.W_pred is not None:
        pred = zoo.W_pred.copy()
        for v, frames in enumerate(zoo.frames):
            for i, f in enumerate(frames):
                lik = f.get(KEY_LIKELIHOOD)
                if lik is None:
                    continue
                lik = np.asarray(lik, np.float64).reshape(-1)
                if lik.shape == (zoo.num_joints,):
                    pred[i, v, ~(lik >= pcutoff)] = np.nan
        W = np.where(zoo.manual[..., None, None], W, pred)
    offsets = [0] * zoo.num_views
    if is_run:
        used = run.read_sources().offsets
        offsets = [used.get(n, 0) for n in zoo.view_names]
    if any(offsets):  # the run's frame t of view v is the view's own frame t + offsets[v]
        n = zoo.num_frames + max(offsets)
        own = np.full((n, *W.shape[1:]), np.nan, np.float32)
        for v, o in enumerate(offsets):
            own[o:o + zoo.num_frames, v] = W[:, v]
        W = own
    skel_file = next((p for p in (annot / "skeleton.json", annot.parent / "skeleton.json") if p.exists()), None)
    mine = Skeleton.load(skel_file) if skel_file else None
    if mine is not None and mine.num_joints != zoo.num_joints:
        raise InputError(files[0], f"has {zoo.num_joints} joints but {skel_file} has {mine.num_joints}")
    if root is not None and root.resolve() != annot.parent.resolve():
        theirs = Skeleton.load(root / "skeleton.json") if (root / "skeleton.json").is_file() else None
        if theirs is not None and mine is not None and list(theirs.names) != list(mine.names):
            raise InputError(files[0], f"skeleton mismatch: joints {list(mine.names)} but {root / 'skeleton.json'} "
                             f"has {list(theirs.names)}")
        count = theirs.num_joints if theirs is not None else None
        if count is None and (root / "annot").is_dir():
            count = load_zoo(root / "annot").num_joints
        if count is not None and count != zoo.num_joints:
            raise InputError(files[0], f"skeleton mismatch: {zoo.num_joints} joints, but {root} has {count}")
    return Tracks(view_names=list(zoo.view_names), W=np.asarray(W, np.float32), files=files)


def track_views(tracks: Tracks, seq, max_lag: int) -> list[np.ndarray]:
    """Each view of ``seq``'s tracks (N_v, P, 2), checked before any work: present, within the
    view's frames, and pairing enough frames with the reference at some lag."""
    from mbw.sync import pair_counts

    out = []
    for k, name in enumerate(seq.view_names):
        if name not in tracks.view_names:
            raise InputError(tracks.files[0].parent, f"no tracks for view {name} (it has {tracks.view_names})")
        v = tracks.view_names.index(name)
        W = tracks.W[:, v]
        n = len(seq.sources[k])
        labeled = np.flatnonzero(np.isfinite(W).all(-1).any(-1))
        if len(labeled) and labeled[-1] >= n:
            raise InputError(tracks.files[v], f"frame {labeled[-1]} is labeled but view {name} has only {n} frames")
        out.append(W[:n])
    for k in range(1, len(out)):
        most = max(pair_counts(out[0], out[k], max_lag).values())
        if most < MIN_TRACK_FRAMES:
            v = tracks.view_names.index(seq.view_names[k])
            raise InputError(tracks.files[v], f"too few overlapping labeled frames: at most {most} frames with 5 "
                             f"or more joints pair with {seq.view_names[0]}'s at any offset within "
                             f"+-{max_lag} (needs {MIN_TRACK_FRAMES}); track the labels first (mbw track) "
                             "or give a run's labels (--tracks RUN)")
    return out


def estimate(seq, method: str = "auto", max_offset: int | None = None, max_frames: int = 3000,
             tracks: Tracks | Callable[[], Tracks | None] | None = None):
    """A :class:`~mbw.sync.SyncResult` for the views of ``seq`` (a MultiViewSequence without
    offsets); ``tracks`` (or a function giving them, called only when needed) for
    ``method="tracks"``, and for ``"auto"`` when the views have no audio."""
    from mbw.io.frames import VideoSource
    from mbw.io.video import read_audio
    from mbw.sync import (
        SyncResult,
        audio_drift,
        audio_lag,
        is_trusted,
        lag_contrast,
        motion_energy,
        signal_lag,
        track_offsets,
    )

    names = seq.view_names
    sources = seq.sources
    lengths = [len(s) for s in sources]
    max_lag = max_offset if max_offset is not None else max(1, min(lengths) // 2)
    fps = [s.fps if isinstance(s, VideoSource) and s.fps > 0 else 0.0 for s in sources]
    rate = [fps[0] / f if fps[0] and f else 1.0 for f in fps]
    audio: list[tuple[np.ndarray, float]] | None = None
    if method in ("auto", "audio"):
        tracks_audio = [read_audio(s.path, AUDIO_RATE) if isinstance(s, VideoSource) else None for s in sources]
        if all(t is not None for t in tracks_audio) and all(f > 0 for f in fps):
            audio = [t for t in tracks_audio if t is not None]
        elif method == "audio":
            k = next(i for i, t in enumerate(tracks_audio) if t is None or not fps[i])
            raise InputError(sources[k].path, "no audio track (or not a video): use --method tracks or motion")
    res = SyncResult(reference=names[0], offsets={})
    if audio is not None:
        ref, ref_start = audio[0]
        t0 = [float(s.times[0]) if isinstance(s, VideoSource) else 0.0 for s in sources]
        for k in range(1, len(names)):
            x, start = audio[k]
            raw, conf = audio_lag(ref, x, AUDIO_RATE, max_lag_s=max_lag / fps[0])  # between the sample arrays
            # event time in each view, measured from its first video frame
            lag = raw + (start - t0[k]) - (ref_start - t0[0])
            res.offsets[names[k]] = int(round(-lag * fps[0]))
            res.rate[names[k]] = fps[0] / fps[k] * audio_drift(ref, x, AUDIO_RATE, raw)
            res.confidence[names[k]] = conf
            res.method[names[k]] = "audio"
        if method == "audio" or is_trusted(res):
            return res
        res = SyncResult(reference=names[0], offsets={})  # the audio cannot tell: the next evidence
    if callable(tracks) and method in ("auto", "tracks"):
        tracks = tracks()
    if method == "tracks" and not isinstance(tracks, Tracks):
        raise ValueError("method='tracks' needs tracks (load_tracks)")
    if isinstance(tracks, Tracks) and method in ("auto", "tracks"):
        views = track_views(tracks, seq, max_lag)
        offsets, curves = track_offsets(views, max_lag, min_frames=MIN_TRACK_FRAMES)
        for k in range(1, len(names)):
            curve = curves[k - 1]
            res.offsets[names[k]] = offsets[k - 1]
            res.rate[names[k]] = rate[k]
            res.confidence[names[k]] = curve.confidence
            res.contrast[names[k]] = lag_contrast(curve.cost)
            res.method[names[k]] = "tracks"
        return res
    energy = []
    for s in sources:
        n = min(len(s), max_frames)
        energy.append(motion_energy(s[i] for i in range(n)))
    for k in range(1, len(names)):
        d, conf = signal_lag(energy[0], energy[k], max_lag)
        res.offsets[names[k]] = d
        res.rate[names[k]] = rate[k]
        res.confidence[names[k]] = conf
        res.method[names[k]] = "motion"
    return res


def tracks_for(root: Path, seq, method: str, tracks: Path | None, pcutoff: float = PCUTOFF,
               max_offset: int | None = None) -> Tracks | Callable[[], Tracks | None] | None:
    """The tracks :func:`estimate` gets for ``method``, checked (:func:`track_views`) before any
    work: ``tracks`` when given; for ``tracks``, ``root/annot`` (an InputError when it has none);
    for ``auto``, a function loading ``root/annot``'s, called only when the views have no audio,
    which gives None (and says why) when they cannot tell the offsets."""
    max_lag = max_offset if max_offset is not None else max(1, min(len(s) for s in seq.sources) // 2)
    if tracks is not None:
        found = load_tracks(tracks, root, pcutoff)
        track_views(found, seq, max_lag)  # bad tracks stop here, before any work
        return found
    if method == "tracks":
        if not (root / "annot").is_dir():
            raise InputError(root / "annot", "no labels to sync from: give --tracks PATH")
        found = load_tracks(root / "annot", root, pcutoff)
        track_views(found, seq, max_lag)
        return found
    if method == "auto" and (root / "annot").is_dir():
        def own_labels() -> Tracks | None:  # only when the views have no audio
            try:
                found = load_tracks(root / "annot", root, pcutoff)
                track_views(found, seq, max_lag)
            except InputError as exc:
                print(f"mbw: not syncing from the labels ({exc}); using image motion")
                return None
            return found
        return own_labels
    return None


def zero_offsets(images: Path) -> list[int]:
    """A zero offset per ``CAM_<k>`` view of ``images`` (the views as they are, to be synced);
    InputError when it is not a folder."""
    from mbw.io.zoo import is_view_name

    if not images.is_dir():
        raise InputError(images, "not a folder of CAM_<k> views")
    names = {p.name if p.is_dir() else p.stem for p in images.iterdir() if is_view_name(p.name if p.is_dir()
                                                                                         else p.stem)}
    return [0] * max(1, len(names))
