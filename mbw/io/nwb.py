"""NWB (Neurodata Without Borders) pose files, written with pynwb and ndx-pose (the ``io`` extra).

:func:`write_nwb` writes one ``PoseEstimation`` per view in the ``behavior`` processing module,
with one ``PoseEstimationSeries`` per joint (x, y in pixels; the joint's likelihood as its
confidence; every frame present, NaN where the joint is missing; each frame's time in seconds),
the skeleton in ``Skeletons``, and the 3D per frame as the ``PoseEstimation`` named ``mbw_3d``
(x, y, z in mbw's canonical frame, up to scale). :func:`read_nwb_pose` reads such a file back.
NWB pose-estimation series have no manual flag: importing labels for training from NWB goes
through sleap-io's reader of ndx-pose training annotations (``mbw import FILE.nwb``).
"""

from __future__ import annotations

import datetime
import json
import os
import warnings
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import atomic_path
from mbw.io.interchange import MultiViewKeypoints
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
    path = Path(path)
    t = frame_times(kp, rate)
    nwb = pynwb.NWBFile(session_description="keypoints labeled by mbw", identifier=f"mbw-{path.stem}",
                        session_start_time=datetime.datetime(1970, 1, 1, tzinfo=datetime.UTC),
                        notes=json.dumps({"mbw_views": list(kp.view_names)}))
    behavior = nwb.create_processing_module(name="behavior", description="pose estimation by mbw")
    edges = np.asarray(kp.skeleton.bones, np.uint8).reshape(-1, 2)
    skel = ndx_pose.Skeleton(name="mbw", nodes=list(kp.skeleton.names), edges=edges)
    behavior.add(ndx_pose.Skeletons(skeletons=[skel]))
    names = list(kp.skeleton.names)
    for k, view in enumerate(kp.view_names):
        series: list = []
        for j, joint in enumerate(names):
            series.append(ndx_pose.PoseEstimationSeries(
                name=joint, description=f"{joint} in view {view}", data=kp.W[:, k, j].astype(np.float64),
                unit="pixels", reference_frame="(0, 0) is the centre of the top-left pixel",
                timestamps=t if j == 0 else series[0], confidence=kp.likelihood[:, k, j].astype(np.float64),
                confidence_definition="likelihood of the sample under mbw's shape prior (1: a manual label)"))
        video = kp.videos[k]
        behavior.add(ndx_pose.PoseEstimation(
            name=view, pose_estimation_series=series, description=f"2D keypoints of view {view}",
            original_videos=[str(video)] if video is not None else None, skeleton=skel,
            source_software="mbw", scorer="mbw"))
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


def read_nwb_pose(path: str | os.PathLike) -> MultiViewKeypoints:
    """Read an NWB file's ``PoseEstimation`` containers (one per view, ``mbw_3d`` as the 3D) as
    :class:`MultiViewKeypoints` (no sample is manual). Frame ``i`` is the series' ``i``-th entry."""
    path = Path(path)
    pynwb, _ = _libs(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        with pynwb.NWBHDF5IO(str(path), mode="r", load_namespaces=True) as io:
            nwb = io.read()
            try:
                order = [str(v) for v in json.loads(nwb.notes or "{}").get("mbw_views", [])]
            except (ValueError, AttributeError, TypeError):
                order = []
            behavior = nwb.processing["behavior"]
            views: list[str] = []
            W: list[np.ndarray] = []
            lik: list[np.ndarray] = []
            S: np.ndarray | None = None
            names: list[str] = []
            bones: list[tuple[int, int]] = []
            for name, obj in behavior.data_interfaces.items():
                if type(obj).__name__ != "PoseEstimation":
                    continue
                joints = list(obj.skeleton.nodes[:]) if obj.skeleton is not None else list(obj.pose_estimation_series)
                data = np.stack([np.asarray(obj.pose_estimation_series[j].data[:], np.float32) for j in joints], 1)
                if name == NAME_3D:
                    S = data
                    continue
                conf = np.stack([np.asarray(obj.pose_estimation_series[j].confidence[:], np.float32)
                                 for j in joints], 1)
                if not names:
                    names = [str(j) for j in joints]
                    edges = obj.skeleton.edges[:] if obj.skeleton is not None else []
                    bones = [(int(e[0]), int(e[1])) for e in edges]
                elif [str(j) for j in joints] != names:
                    raise InputError(path, f"skeleton mismatch between views: {name} has {joints}, not {names}")
                views.append(str(name))
                W.append(data)
                lik.append(conf)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - h5py/hdmf raise many types for a damaged file
        raise InputError(path, f"not a readable NWB pose file ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:160]})") from None
    if not views:
        raise InputError(path, "no PoseEstimation in the behavior processing module")
    if sorted(order) == sorted(views):  # the order mbw wrote (NWB keeps containers by name)
        pick = [views.index(v) for v in order]
        views, W, lik = order, [W[i] for i in pick], [lik[i] for i in pick]
    n = max(len(w) for w in W)
    if any(len(w) != n for w in W):
        raise InputError(path, "views have pose series of different lengths")
    Wa = np.stack(W, 1)
    return MultiViewKeypoints(view_names=views, W=Wa, skeleton=Skeleton(names=tuple(names), bones=tuple(bones)),
                              manual=np.zeros(Wa.shape[:2], bool), likelihood=np.stack(lik, 1), S=S,
                              source=str(path))
