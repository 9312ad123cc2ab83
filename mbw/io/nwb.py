"""NWB (Neurodata Without Borders) pose files, read and written with pynwb and ndx-pose (the ``io`` extra).

:func:`read_nwb` reads the pose files that tools write, in every ndx-pose layout in use: each
2D ``PoseEstimation`` (anywhere in the file, also inside a ``MultiCameraPoseEstimation``) is one
camera view, named after its camera ``Device`` (else after itself). Its ``PoseEstimationSeries``
are machine predictions: candidates (``manual`` False) with the series' confidence as likelihood
(1 for a series without one);
frame ``i`` is a series' ``i``-th entry, or, where the series leave out different frames (as
sleap-io writes them), the frame at the entry's time. The joints are the ``Skeleton``'s nodes (ndx-pose 0.2 and
later), the ``nodes`` on the ``PoseEstimation`` (0.1, as DLC2NWB writes them), or the series'
names. Manual labels are ``PoseTraining`` training frames: each ``TrainingFrame`` is one view's
frame (``source_video_frame_index`` of its ``source_video``), in the view whose ``PoseEstimation``
has the same source video (or video file), or in a view of its own. A 3D ``PoseEstimation``
(``mbw_3d``, or a ``MultiCameraPoseEstimation``'s own series) is the 3D.

:func:`write_nwb` writes one ``PoseEstimation`` per view in the ``behavior`` processing module,
linked to a camera ``Device`` named after the view and to the view's video (an external
``ImageSeries`` in ``PoseTraining``'s source videos), with one ``PoseEstimationSeries`` per
joint (x, y in pixels; the joint's likelihood as its confidence; every frame present, NaN where
the joint is missing; each frame's time in seconds); the manual labels as ``PoseTraining``
training frames; the skeleton in ``Skeletons``; and the 3D per frame as the ``PoseEstimation``
named ``mbw_3d`` (x, y, z in mbw's canonical frame, up to scale). ``mbw import`` reads it back
with the same manual labels.
"""

from __future__ import annotations

import datetime
import json
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import atomic_path
from mbw.io.interchange import MultiViewKeypoints, check_same_skeleton
from mbw.skeleton import Skeleton

NAME_3D = "mbw_3d"


def _libs(path: Path | None = None):
    try:
        import ndx_pose
        import pynwb
    except ImportError:
        raise InputError(path, "NWB files need pynwb and ndx-pose: pip install 'mbw[io]'") from None
    return pynwb, ndx_pose


def frame_times(kp: MultiViewKeypoints, rate: float | None = None) -> np.ndarray:
    """(N,) seconds of each frame: the first view's own frame times when it is a video (variable
    frame rates stay exact), else ``i / rate`` (30 Hz by default)."""
    from mbw.io.frames import VideoSource, open_source

    v0 = kp.videos[0]
    if rate is None and v0 is not None and Path(v0).exists():
        src = open_source(v0)
        if isinstance(src, VideoSource):
            t = src.times
            idx = np.arange(kp.num_frames) + kp.offsets[0]
            if idx[-1] < len(t):
                return t[idx] - t[0]
            rate = src.fps or None
    return np.arange(kp.num_frames) / float(rate or 30.0)


def write_nwb(kp: MultiViewKeypoints, path: str | os.PathLike, rate: float | None = None) -> Path:
    """Write ``kp`` as an NWB file at ``path``, atomically (see module docstring)."""
    pynwb, ndx_pose = _libs()
    from pynwb.image import ImageSeries

    path = Path(path)
    t = frame_times(kp, rate)
    offsets = {view: int(o) for view, o in zip(kp.view_names, kp.offsets, strict=True)}
    nwb = pynwb.NWBFile(session_description="keypoints labeled by mbw", identifier=f"mbw-{path.stem}",
                        session_start_time=datetime.datetime(1970, 1, 1, tzinfo=datetime.UTC),
                        notes=json.dumps({"mbw_views": list(kp.view_names), "mbw_offsets": offsets}))
    behavior = nwb.create_processing_module(name="behavior", description="pose estimation by mbw")
    edges = np.asarray(kp.skeleton.bones, np.uint8).reshape(-1, 2)
    skel = ndx_pose.Skeleton(name="mbw", nodes=list(kp.skeleton.names), edges=edges)
    behavior.add(ndx_pose.Skeletons(skeletons=[skel]))
    names = list(kp.skeleton.names)
    present = kp.present
    sources: list = []
    training: list = []
    for k, view in enumerate(kp.view_names):
        device = nwb.create_device(name=view, description=f"the camera of view {view}")
        video = kp.videos[k]
        source = ImageSeries(name=f"video_{view}", description=f"the video of view {view}", unit="NA",
                             format="external", external_file=[str(video) if video is not None else "unknown"],
                             starting_frame=[0], timestamps=t, device=device)
        sources.append(source)
        series: list = []
        for j, joint in enumerate(names):
            series.append(ndx_pose.PoseEstimationSeries(
                name=joint, description=f"{joint} in view {view}", data=kp.W[:, k, j].astype(np.float64),
                unit="pixels", reference_frame="(0, 0) is the centre of the top-left pixel",
                timestamps=t if j == 0 else series[0], confidence=kp.likelihood[:, k, j].astype(np.float64),
                confidence_definition="likelihood of the joint under mbw's shape prior (1: a manual label)"))
        behavior.add(ndx_pose.PoseEstimation(
            name=view, pose_estimation_series=series, description=f"2D keypoints of view {view}",
            skeleton=skel, device=device, source_video=source, source_software="mbw", scorer="mbw"))
        for i in np.flatnonzero(kp.manual[:, k] & present[:, k].any(-1)):
            instance = ndx_pose.SkeletonInstance(name="instance", node_locations=kp.W[i, k].astype(np.float64),
                                                 node_visibility=present[i, k], skeleton=skel)
            training.append(ndx_pose.TrainingFrame(
                name=f"{view}_{i:06d}", skeleton_instances=ndx_pose.SkeletonInstances(skeleton_instances=[instance]),
                source_video=source, source_video_frame_index=np.uint64(i + offsets[view])))
    behavior.add(ndx_pose.PoseTraining(training_frames=ndx_pose.TrainingFrames(training_frames=training),
                                       source_videos=ndx_pose.SourceVideos(image_series=sources)))
    if kp.S is not None:
        series = []
        for j, joint in enumerate(names):
            series.append(ndx_pose.PoseEstimationSeries(
                name=joint, description=f"{joint} in 3D", data=np.asarray(kp.S[:, j], np.float64),
                unit="arbitrary (mbw's canonical frame, up to scale)", reference_frame="canonical object frame",
                timestamps=t if j == 0 else series[0],
                confidence=np.where(np.isfinite(kp.S[:, j]).all(-1), 1.0, np.nan),
                confidence_definition="1 where the frame has 3D"))
        behavior.add(ndx_pose.PoseEstimation(name=NAME_3D, pose_estimation_series=series, skeleton=skel,
                                             description="3D keypoints per frame (up to scale)",
                                             source_software="mbw"))
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not end in '.nwb'")  # the temporary name
        with pynwb.NWBHDF5IO(str(tmp), mode="w") as io:
            io.write(nwb)
    return path


# -- reading -------------------------------------------------------------------------------------


@dataclass
class _View:
    """One camera view found in a file: its 2D series (N, P, 2), confidence (N, P), video."""

    name: str
    pe_name: str
    joints: list[str]
    bones: list[tuple[int, int]]
    W: np.ndarray
    likelihood: np.ndarray
    video: Path | None
    source: object = None  # the ImageSeries it was computed from, when linked
    offset: int = 0
    labels: dict[int, np.ndarray] = field(default_factory=dict)  # manual: frame -> (P, 2)


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _video(path: Path, names) -> Path | None:
    """The first of ``names`` (paths as the file stores them) that exists: as given (absolute) or
    relative to the NWB file's folder, else by its file name beside the NWB file (a path from
    another computer)."""
    for name in names or []:
        name = _text(name).replace("\\", "/")
        p = Path(name)
        for cand in ([p] if p.is_absolute() else [path.parent / p]) + [path.parent / p.name]:
            if name and cand.exists():
                return cand
    return None


def _multi_device_error(path: Path) -> str | None:
    """A message for a PoseEstimation linking several cameras (ndx-pose < 0.4), which pynwb with
    ndx-pose 0.4 cannot read: which camera each 2D point is in is not stored."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            found: list[str] = []

            def visit(name: str, obj) -> None:
                if isinstance(obj, h5py.Group) and _text(obj.attrs.get("neurodata_type", "")) == "PoseEstimation":
                    cams = [k for k in obj if _text(f[f"{name}/{k}"].attrs.get("neurodata_type", "")) in
                            ("Device", "CalibratedCamera") and isinstance(obj.get(k, getlink=True), h5py.SoftLink)]
                    if len(cams) > 1 and not found:
                        found.append(f"PoseEstimation '{name}' links {len(cams)} cameras ({', '.join(cams)}) but has "
                                     "one set of series, so which camera a point is in is not stored; write one "
                                     "PoseEstimation per camera (ndx-pose 0.4: inside a MultiCameraPoseEstimation)")

            f.visititems(visit)
    except Exception:  # noqa: BLE001 - only a better message is at stake
        return None
    return found[0] if found else None


def _series(pe, joints: list[str], path: Path, dims: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(N, P, dims) positions and (N, P) confidences of ``pe``'s series of ``joints``, frame ``i``
    at entry ``i`` when every series has every frame; else placed by time (:func:`_place`)."""
    data, conf, times = [], [], []
    for j in joints:
        if j not in pe.pose_estimation_series:
            raise InputError(path, f"PoseEstimation '{pe.name}': joint '{j}' of its skeleton has no series")
        s = pe.pose_estimation_series[j]
        d = np.asarray(s.data[:], np.float32)
        if d.ndim != 2 or (dims is not None and d.shape[1] != dims):
            raise InputError(path, f"PoseEstimation '{pe.name}': series '{j}' has shape {d.shape}, the others "
                             f"(N, {dims})")
        dims = d.shape[1]
        c = np.asarray(s.confidence[:], np.float32) if s.confidence is not None else np.ones(len(d), np.float32)
        if len(c) != len(d):
            raise InputError(path, f"PoseEstimation '{pe.name}': series '{j}' has {len(d)} positions but {len(c)} "
                             "confidences")
        t = np.asarray(s.timestamps[:], np.float64) if s.timestamps is not None else None
        data.append(d)
        conf.append(c)
        times.append((t, s))
    given = [t for t, _ in times if t is not None]
    if len({len(d) for d in data}) == 1 and all(np.array_equal(t, given[0]) for t in given) and \
            not (given and _has_gaps(given[0])):
        return np.stack(data, 1), np.stack(conf, 1)
    return _place(pe, joints, path, data, conf, times)


def _has_gaps(t: np.ndarray) -> bool:
    """Times that skip frames: a step over 1.5 times the typical one (jitter is not a gap)."""
    step = np.diff(t)
    return len(step) > 1 and float(step.max()) > 1.5 * float(np.median(step))


def _place(pe, joints, path, data, conf, times) -> tuple[np.ndarray, np.ndarray]:
    """Series with different frames (sleap-io leaves out each joint's missing frames): entry at
    time ``t`` is frame ``round((t - t0) * rate)``, ``rate`` the series' own (or the source
    video's, or one over the typical step between times) and ``t0`` the source video's start (0)."""
    video = pe.source_video
    rate = next((float(s.rate) for _, s in times if s.rate), None) or (
        float(video.rate) if video is not None and video.rate else None)
    stamps = [t if t is not None else (s.starting_time or 0.0) + np.arange(len(d)) / rate
              for (t, s), d in zip(times, data, strict=True)] if rate else [t for t, _ in times]
    if rate is None and all(t is not None for t in stamps):
        step = np.diff(np.unique(np.concatenate(stamps)))
        rate = 1.0 / float(np.median(step)) if len(step) else None
    if rate is None or any(t is None for t in stamps):
        raise InputError(path, f"PoseEstimation '{pe.name}': its series have different lengths and no times or "
                         "rate to place their entries on frames")
    t0 = 0.0
    if video is not None:
        t0 = float(video.timestamps[0]) if video.timestamps is not None else float(video.starting_time or 0.0)
    frames = [np.rint((np.asarray(t) - t0) * rate).astype(np.int64) for t in stamps]
    if min(int(f.min(initial=0)) for f in frames) < 0:
        raise InputError(path, f"PoseEstimation '{pe.name}': a series starts before its video ({t0} s)")
    n = 1 + max(int(f.max(initial=-1)) for f in frames)
    W = np.full((n, len(joints), data[0].shape[1]), np.nan, np.float32)
    lik = np.full((n, len(joints)), np.nan, np.float32)
    for j, (f, d, c) in enumerate(zip(frames, data, conf, strict=True)):
        W[f, j], lik[f, j] = d, c
    return W, lik


def _skeleton_of(pe) -> tuple[list[str], list[tuple[int, int]]]:
    if pe.skeleton is not None:
        edges = pe.skeleton.edges[:] if pe.skeleton.edges is not None else []
        return [_text(n) for n in pe.skeleton.nodes[:]], [(int(e[0]), int(e[1])) for e in edges]
    return sorted(pe.pose_estimation_series), []


def _read_file(path: Path, ndx_pose, pynwb) -> tuple[list[_View], tuple[np.ndarray, list[str]] | None, list[str]]:
    """The views of one NWB file, its 3D and the 3D's joints (or None), and the view order mbw
    wrote (or [])."""
    views: list[_View] = []
    S = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # cached namespaces of other versions, deprecated fields
        io = None
        try:
            io = pynwb.NWBHDF5IO(str(path), mode="r", load_namespaces=True)
            nwb = io.read()
        except Exception as exc:  # noqa: BLE001 - h5py/hdmf raise many types for a damaged file
            if io is not None:
                io.close()
            raise InputError(path, _multi_device_error(path) or
                             f"not a readable NWB file ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:160]})") from None
        try:
            try:
                doc = json.loads(nwb.notes or "{}")
                order = [str(v) for v in doc.get("mbw_views", [])]
                offsets = {str(k): int(v) for k, v in doc.get("mbw_offsets", {}).items()}
            except (ValueError, AttributeError, TypeError):
                order, offsets = [], {}
            objects = sorted(nwb.objects.values(), key=lambda o: (o.parent.name if o.parent else "", o.name))
            for obj in objects:
                if isinstance(obj, ndx_pose.MultiCameraPoseEstimation) and obj.pose_estimation_series:
                    joints, _ = _skeleton_of(obj)
                    S = (_series(obj, joints, path, 3)[0], joints)
                if not isinstance(obj, ndx_pose.PoseEstimation) or not obj.pose_estimation_series:
                    continue
                joints, bones = _skeleton_of(obj)
                data, conf = _series(obj, joints, path, None)
                if data.shape[-1] == 3:
                    if obj.name == NAME_3D or S is None:
                        S = (data, joints)
                    continue
                device = obj.device
                videos = list(obj.source_video.external_file[:]) if obj.source_video is not None and \
                    obj.source_video.external_file is not None else list(obj.original_videos or [])
                name = device.name if device is not None else obj.name
                views.append(_View(name=str(name), pe_name=str(obj.name), joints=joints, bones=bones, W=data,
                                   likelihood=conf, video=_video(path, videos), source=obj.source_video,
                                   offset=offsets.get(str(name), 0)))
            for obj in objects:
                if isinstance(obj, ndx_pose.TrainingFrame):
                    _training_frame(obj, views, path, offsets)
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - a file whose groups are not what their types say
            raise InputError(path, f"malformed NWB pose file ({type(exc).__name__}: "
                             f"{' '.join(str(exc).split())[:160]})") from None
        finally:
            io.close()
    return views, S, order


def _training_frame(tf, views: list[_View], path: Path, offsets: dict[str, int]) -> None:
    """Put one TrainingFrame's skeleton instance into its view (a new one for a video no
    PoseEstimation was computed from)."""
    instances = list(tf.skeleton_instances.skeleton_instances.values())
    if not instances:
        return
    if len(instances) > 1:
        raise InputError(path, f"training frame '{tf.name}' has {len(instances)} skeleton instances: mbw labels "
                         "one animal")
    src, index = tf.source_video, tf.source_video_frame_index
    if src is None or index is None:
        raise InputError(path, f"training frame '{tf.name}' names no source video and frame index (mbw needs "
                         "labels on video frames)")
    files = list(src.external_file[:]) if src.external_file is not None else []
    video = _video(path, files)
    view = next((v for v in views if v.source is src), None) or next(
        (v for v in views if v.source is None and video is not None and v.video is not None
         and v.video.resolve() == video.resolve()), None)
    inst = instances[0]
    joints = [_text(n) for n in inst.skeleton.nodes[:]]
    if view is None:
        edges = inst.skeleton.edges[:] if inst.skeleton.edges is not None else []
        view = _View(name=str(src.name), pe_name="", joints=joints, bones=[(int(e[0]), int(e[1])) for e in edges],
                     W=np.empty((0, len(joints), 2), np.float32), likelihood=np.empty((0, len(joints)), np.float32),
                     video=video, source=src, offset=offsets.get(str(src.name), 0))
        views.append(view)
    if sorted(joints) != sorted(view.joints):
        raise InputError(path, f"training frame '{tf.name}' has joints {joints} but view {view.name} has "
                         f"{view.joints}")
    xy = np.asarray(inst.node_locations[:], np.float32)[:, :2]
    if inst.node_visibility is not None:
        xy = np.where(np.asarray(inst.node_visibility[:], bool)[:, None], xy, np.nan)
    frame = int(index) - view.offset
    if frame < 0:
        raise InputError(path, f"training frame '{tf.name}': frame {int(index)} is before the view's first frame")
    view.labels[frame] = xy[[joints.index(j) for j in view.joints]]


def _unique_names(views: list[_View], files: list[Path]) -> list[str]:
    """View names: the cameras' (or PoseEstimations'), else the videos', else the files' names."""
    for names in ([v.name for v in views], [v.video.stem if v.video else "" for v in views],
                  [f"{f.stem}_{v.pe_name or v.name}" for v, f in zip(views, files, strict=True)]):
        if all(names) and len(set(names)) == len(names):
            return names
    return [f"view{k + 1}" for k in range(len(views))]


def read_nwb(paths: Sequence[str | os.PathLike] | str | os.PathLike) -> MultiViewKeypoints:
    """Read one NWB file with a ``PoseEstimation`` per camera, or one file per camera (see the
    module docstring), as :class:`MultiViewKeypoints`."""
    paths = [Path(paths)] if isinstance(paths, str | os.PathLike) else [Path(p) for p in paths]
    pynwb, ndx_pose = _libs(paths[0])
    views: list[_View] = []
    files: list[Path] = []
    S = None
    order: list[str] = []
    for path in paths:
        if not path.is_file():
            raise InputError(path, "file not found" if not path.exists() else "expected an NWB file, got a folder")
        found, s, o = _read_file(path, ndx_pose, pynwb)
        if not found:
            raise InputError(path, "no 2D PoseEstimation series and no training frames (nothing to import)")
        views += found
        files += [path] * len(found)
        S = S if S is not None else s
        order = order or o
    check_same_skeleton([sorted(v.joints) for v in views], [str(f) for f in files])
    joints = views[0].joints
    S3 = None  # the 3D in the views' joint order; a 3D of other joints is left out
    if S is not None and sorted(S[1]) == sorted(joints):
        S3 = S[0][:, [S[1].index(j) for j in joints]]
    n = max([len(v.W) for v in views] + [max(v.labels, default=-1) + 1 for v in views])
    W = np.full((n, len(views), len(joints), 2), np.nan, np.float32)
    lik = np.full((n, len(views), len(joints)), np.nan, np.float32)
    manual = np.zeros((n, len(views)), bool)
    for k, v in enumerate(views):
        perm = [v.joints.index(j) for j in joints]
        W[: len(v.W), k], lik[: len(v.W), k] = v.W[:, perm], v.likelihood[:, perm]
        for i, xy in v.labels.items():
            W[i, k], lik[i, k], manual[i, k] = xy[perm], 1.0, True
    lik = np.where(np.isfinite(W).all(-1), lik, np.nan)
    view_names = _unique_names(views, files)
    pick = list(range(len(views)))
    if order and sorted(order) == sorted(view_names):  # the order mbw wrote (NWB keeps containers by name)
        pick = [view_names.index(nm) for nm in order]
    return MultiViewKeypoints(
        view_names=[view_names[i] for i in pick], W=W[:, pick], likelihood=lik[:, pick], manual=manual[:, pick],
        skeleton=Skeleton(names=tuple(joints), bones=tuple(views[0].bones)),
        videos=[views[i].video for i in pick], S=S3, offsets=[views[i].offset for i in pick],
        source=", ".join(dict.fromkeys(str(p) for p in paths)))
