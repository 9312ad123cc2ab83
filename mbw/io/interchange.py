"""Multi-view 2D keypoints as other tools see them, and the two ends every format shares.

:class:`MultiViewKeypoints` is what a format reader returns and a writer takes: N frames x V
views x P joints with a likelihood per joint, which samples a person labeled, the skeleton and
each view's video. :func:`write_zoo_root` turns one into an MBW-Zoo folder (``mbw import``);
:func:`load_run` reads a run directory's final labels into one (``mbw export``).

Each view of an imported folder is ``images/CAM_<k>``: a symbolic link to the view's video or
frame folder (nothing is copied or modified), and ``views.json`` keeps the original view names.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mbw.errors import InputError
from mbw.io.atomic import default_mode
from mbw.io.zoo import KEY_LIKELIHOOD, KEY_SOURCE_SCORE, load_zoo, make_frames, save_zoo
from mbw.skeleton import Skeleton


def _unset() -> np.ndarray:
    return np.empty(0)


@dataclass
class EmbeddedFrames:
    """A view's images stored inside the label file (a SLEAP ``.pkg.slp``), not in a video:
    ``frames`` the original frame numbers, in the order of the samples (sample ``i`` is frame
    ``frames[i]``), ``read(frame)`` one of them as (H, W, 3) uint8 RGB. :func:`write_zoo_root`
    writes them as the view's frame folder."""

    frames: list[int]
    read: Callable[[int], np.ndarray]


@dataclass
class MultiViewKeypoints:
    """2D keypoints of V views (see module docstring).

    ``W`` (N, V, P, 2) float32 pixels, NaN where missing; ``likelihood`` (N, V, P) float32 in
    [0, 1], NaN where missing; ``manual`` (N, V) bool, the sample is a person's label; ``S``
    (N, P, 3) optional 3D per frame; ``videos`` one video file or frame folder per view (None
    where unknown); ``source`` the file(s) read, for messages; ``offsets`` per view: frame ``i``
    here is frame ``i + offsets[v]`` of the view's video; ``stored_videos`` per view, the video
    path as the source file names it (for messages when it is not found); ``score`` (N, V, P)
    the source tool's own per-joint score where it is not a probability (SLEAP's), from which
    ``likelihood`` was mapped; None otherwise; ``embedded`` per view, its images when the label
    file holds them (:class:`EmbeddedFrames`), for views without a video.
    """

    view_names: list[str]
    W: np.ndarray
    skeleton: Skeleton
    manual: np.ndarray = field(default_factory=_unset)  # default: samples with a joint
    likelihood: np.ndarray = field(default_factory=_unset)  # default: 1 where present
    videos: Sequence[Path | None] = ()
    S: np.ndarray | None = None
    source: str = ""
    offsets: list[int] = field(default_factory=list)
    stored_videos: Sequence[str | None] = ()
    score: np.ndarray | None = None
    embedded: Sequence[EmbeddedFrames | None] = ()

    def __post_init__(self) -> None:
        self.W = np.asarray(self.W, np.float32)
        if self.W.ndim != 4 or self.W.shape[-1] != 2:
            raise ValueError(f"W must be (N, V, P, 2), got {self.W.shape}")
        n, v, p, _ = self.W.shape
        present = np.all(np.isfinite(self.W), axis=-1)
        if self.manual.size == 0:
            self.manual = np.any(present, axis=-1)
        self.manual = np.asarray(self.manual, bool).reshape(n, v)
        if self.likelihood.size == 0:
            self.likelihood = np.where(present, 1.0, np.nan).astype(np.float32)
        self.likelihood = np.asarray(self.likelihood, np.float32).reshape(n, v, p)
        self.videos = list(self.videos) if len(self.videos) else [None] * v
        if not self.offsets:
            self.offsets = [0] * v
        if len(self.view_names) != v or len(self.videos) != v:
            raise ValueError(f"{len(self.view_names)} view names and {len(self.videos)} videos for {v} views")
        if p != self.skeleton.num_joints:
            raise ValueError(f"W has {p} joints but the skeleton has {self.skeleton.num_joints}")

    @property
    def num_frames(self) -> int:
        return self.W.shape[0]

    @property
    def num_views(self) -> int:
        return self.W.shape[1]

    @property
    def present(self) -> np.ndarray:
        """(N, V, P) bool: the joint has a position."""
        return np.asarray(np.all(np.isfinite(self.W), axis=-1))


def check_same_skeleton(names: Sequence[Sequence[str]], files: Sequence[str | os.PathLike]) -> list[str]:
    """The joint names every view shares; InputError naming the first view file that differs."""
    for other, f in zip(names[1:], files[1:], strict=True):
        if list(other) != list(names[0]):
            raise InputError(f, f"skeleton mismatch between views: joints {list(other)} but "
                             f"{Path(files[0]).name} has {list(names[0])}")
    return list(names[0])


# -- import: to an MBW-Zoo folder --------------------------------------------------------------


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "output folder exists and is not empty (import writes a new MBW-Zoo folder)")


def write_zoo_root(kp: MultiViewKeypoints, out: str | os.PathLike, num_frames: int | None = None) -> Path:
    """Write ``kp`` as an MBW-Zoo folder at ``out`` (new or empty): ``annot/CAM_<k>.pkl`` (manual
    samples in ``W_GT``; the other samples, when there are any, in ``W_Predictions`` with their
    ``likelihood``, and the tool's own ``source_score`` where ``kp.score`` has one),
    ``images/CAM_<k>`` links to the videos (a view with :class:`EmbeddedFrames` and no video gets
    them as a folder of PNGs ``images/CAM_<k>/img<frame:06d>.png``), ``skeleton.json`` and
    ``views.json``. A view may hold predictions alone (no manual sample): ``mbw lift`` takes it.

    Videos are opened first (a truncated one is an InputError naming it); labels beyond a video's
    end, and manual labels outside the image (:func:`mbw.sequence.check_inside_image`, the rule of
    ``mbw label`` and ``mbw fit``) are an InputError naming the label source, the frame, view and
    joint; all is written to a temporary folder that is renamed into place only when complete, so
    a failure leaves nothing.
    """
    from mbw.io.frames import open_source
    from mbw.sequence import check_inside_image

    out = Path(out)
    _check_out(out)
    v = kp.num_views
    lengths: list[int] = []
    sizes: list[tuple[int, int]] = []
    videos: list[Path | None] = []
    for k, video in enumerate(kp.videos):
        inside = kp.embedded[k] if k < len(kp.embedded) else None
        if video is None and inside is not None:
            first = np.asarray(inside.read(inside.frames[0]))
            lengths.append(len(inside.frames))
            sizes.append((first.shape[1], first.shape[0]))
            videos.append(None)
            continue
        if video is None:
            stored = kp.stored_videos[k] if k < len(kp.stored_videos) else None
            where = f" (the labels name {stored}: not there, nor beside the labels)" if stored else ""
            raise InputError(kp.source or None, f"view {kp.view_names[k]}: no video or frame folder found{where}; "
                             "give --videos, one per view (the images are needed to train)")
        src = open_source(video)
        lengths.append(len(src))
        sizes.append(src.size)
        videos.append(Path(video).resolve())
    n = int(num_frames or max(lengths))
    labeled = np.any(kp.present, axis=-1)  # (N, V)
    for k in range(v):
        beyond = np.flatnonzero(labeled[lengths[k]:, k])
        if beyond.size:
            raise InputError(kp.videos[k], f"view {kp.view_names[k]}: frame {lengths[k] + beyond[0]} is labeled in "
                             f"{kp.source} but the video has only {lengths[k]} frames (it ends early)")
        if not np.any(labeled[:, k]):  # predictions alone are fine: `mbw lift` takes them
            raise InputError(kp.source or None, f"view {kp.view_names[k]} has no labels (manual or predicted)")
    check_inside_image(np.where(kp.manual[..., None, None], kp.W, np.nan), sizes, kp.view_names, kp.source or None,
                       kp.skeleton.names)
    W = np.full((n, v, kp.skeleton.num_joints, 2), np.nan, np.float32)
    lik = np.full((n, v, kp.skeleton.num_joints), np.nan, np.float32)
    m = min(n, kp.num_frames)
    W[:m], lik[:m] = kp.W[:m], kp.likelihood[:m]
    manual = np.zeros((n, v), bool)
    manual[:m] = kp.manual[:m]
    W_gt = np.where(manual[..., None, None], W, np.nan)
    predicted = bool(np.any(~manual & np.any(np.all(np.isfinite(W), axis=-1), axis=-1)))
    frames = make_frames(W_gt, W_pred=W if predicted else None, S_pred=None if kp.S is None else
                         _pad(kp.S, n))
    if predicted:
        for k in range(v):
            for i in range(n):
                frames[k][i][KEY_LIKELIHOOD] = lik[i, k].astype(np.float64)
    if kp.score is not None:  # the tool's own score, beside the likelihood mapped from it
        score = np.full((n, v, kp.skeleton.num_joints), np.nan)
        score[:m] = np.asarray(kp.score, np.float64)[:m]
        for k in range(v):
            for i in range(n):
                if np.isfinite(score[i, k]).any():
                    frames[k][i][KEY_SOURCE_SCORE] = score[i, k]
    names = [f"CAM_{k + 1}" for k in range(v)]
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        tmp.chmod(default_mode(directory=True))  # the folder itself, once renamed into place
        save_zoo(tmp / "annot", names, frames)
        (tmp / "images").mkdir()
        for k, (name, target) in enumerate(zip(names, videos, strict=True)):
            if target is None:
                _write_embedded(kp.embedded[k], tmp / "images" / name)
                videos[k] = out.resolve() / "images" / name
                continue
            link = tmp / "images" / (name + ("" if target.is_dir() else target.suffix.lower()))
            os.symlink(target, link, target_is_directory=target.is_dir())
        kp.skeleton.save(tmp / "skeleton.json")
        (tmp / "views.json").write_text(json.dumps(
            {"views": dict(zip(names, kp.view_names, strict=True)),
             "videos": {nm: str(vd) for nm, vd in zip(names, videos, strict=True)},
             "source": kp.source}, indent=1) + "\n")
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write_embedded(frames: EmbeddedFrames | None, folder: Path) -> None:
    import cv2

    assert frames is not None
    folder.mkdir()
    for f in frames.frames:
        image = np.asarray(frames.read(f), np.uint8)
        if image.ndim == 2 or image.shape[-1] == 1:
            image = np.repeat(image.reshape(*image.shape[:2], 1), 3, -1)
        ok, png = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        if not ok:
            raise InputError(folder, f"frame {f}: cannot encode the embedded image as PNG")
        (folder / f"img{f:06d}.png").write_bytes(png.tobytes())


def _pad(S: np.ndarray, n: int) -> np.ndarray:
    S = np.asarray(S, np.float32)[:n]
    return np.concatenate([S, np.full((n - len(S), *S.shape[1:]), np.nan, np.float32)])


# -- export: from a run directory ----------------------------------------------------------------


def load_run(run: str | os.PathLike) -> MultiViewKeypoints:
    """The final labels of a run directory (``RUN/labels``): every sample's 2D (``W_Predictions``)
    with each joint's likelihood (``likelihood``: see :mod:`mbw.likelihood`; 1 for manual labels),
    the manual flags (``W_GT``), the 3D (``S_Pred``), the skeleton, each view's video and offset,
    and the view names it had before ``mbw import`` (``sources.json``)."""
    from mbw.run_dir import RunDir

    rd = RunDir(run)
    labels = rd.labels
    if not rd.is_finished():
        raise InputError(rd.root, "not a finished run: no labels/ folder (mbw fit writes it at the end)")
    zoo = load_zoo(labels)
    if not rd.skeleton.is_file():
        raise InputError(rd.skeleton, "not found (mbw fit writes it with the final labels)")
    skeleton = Skeleton.load(rd.skeleton)
    if skeleton.num_joints != zoo.num_joints:
        raise InputError(rd.skeleton, f"has {skeleton.num_joints} joints but the labels have {zoo.num_joints}")
    if zoo.W_pred is None:
        raise InputError(labels, "the labels have no W_Predictions (not written by mbw fit?)")
    n, v = zoo.num_frames, zoo.num_views
    manual = zoo.manual
    W = np.where(manual[..., None, None], zoo.W_gt, zoo.W_pred)
    lik3 = np.ones((n, v, zoo.num_joints))
    for k in range(v):
        for i in range(n):
            if manual[i, k]:
                continue
            joint_lik = zoo.frames[k][i].get(KEY_LIKELIHOOD)
            if joint_lik is None:
                raise InputError(labels, f"{zoo.view_names[k]} frame {i}: no '{KEY_LIKELIHOOD}' "
                                 "(not written by mbw fit?)")
            try:
                lik3[i, k] = np.asarray(joint_lik, np.float64).reshape(zoo.num_joints)
            except (TypeError, ValueError):
                raise InputError(labels, f"{zoo.view_names[k]} frame {i}: '{KEY_LIKELIHOOD}' is not "
                                 f"{zoo.num_joints} numbers") from None
    lik3 = np.where(np.isfinite(W).all(-1), lik3, np.nan).astype(np.float32)
    S = None if zoo.S_pred is None else zoo.S_pred[:, 0]
    src = rd.read_sources()
    videos = [Path(src.videos[nm]) if nm in src.videos else None for nm in zoo.view_names]
    names = [src.names.get(nm, nm) for nm in zoo.view_names]  # the names the views had before import
    if len(set(names)) != len(names):
        names = list(zoo.view_names)
    return MultiViewKeypoints(view_names=names, W=W, skeleton=skeleton, manual=manual,
                              likelihood=lik3, videos=videos, S=S, source=str(labels),
                              offsets=[src.offsets.get(nm, 0) for nm in zoo.view_names])
