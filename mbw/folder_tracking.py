"""Tracking an MBW-Zoo folder (``mbw track``'s work): its manual labels propagated through its
video with optical flow, candidate boxes, and the annotations written out with the candidates.

Reads ``INPUT/images/CAM_<k>/`` (or ``CAM_<k>.mp4``; views may differ in length, as recordings
started by hand do before ``mbw sync``: then each view is tracked on its own, flow never crosses
views) and ``INPUT/annot/CAM_<k>.pkl`` (manual labels in ``W_GT``, each view's own frame
numbers). :func:`track_folder` writes ``OUTPUT/annot/CAM_<k>.pkl`` with every input key untouched
plus ``W_Predictions`` (candidates for every frame, NaN where the forward-backward check failed),
``confidence`` (True on manual frames and where every joint has a candidate) and ``BBox``
(padded candidate boxes, smoothed over time). The input folder is never written.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mbw.boxes import CANDIDATE_PAD, sequence_boxes
from mbw.errors import ConfigError, InputError
from mbw.io.atomic import check_outside
from mbw.io.frames import VIDEO_SUFFIXES
from mbw.io.zoo import KEY_BBOX, KEY_CONFIDENCE, KEY_W_PRED, is_view_name, load_zoo, save_zoo
from mbw.sequence import MultiViewSequence, validate_labels
from mbw.tracking import FlowConfig, TrackResult


@dataclass(frozen=True)
class TrackPaths:
    """The folders of one tracking: ``input`` (an MBW-Zoo folder, only read), ``output`` (its
    ``annot/`` is written) and ``cache_dir`` (tracks cached there, None: no cache). Made, they are
    checked: the input folder exists and the output is not inside it (InputError)."""

    input: Path
    output: Path
    cache_dir: Path | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "input", Path(self.input))
        object.__setattr__(self, "output", Path(self.output))
        if not self.input.is_dir():
            raise InputError(self.input, "input folder not found")
        check_outside(self.output, self.input)


@dataclass
class TrackConfig:
    """How a folder is tracked: the flow (:class:`~mbw.tracking.FlowConfig`, the one ``mbw fit``'s
    ``bootstrap.flow`` is), the boxes' padding (this fraction of the keypoints' larger extent on
    every side) and their smoothing window (frames; 1: no smoothing)."""

    flow: FlowConfig = field(default_factory=FlowConfig)
    box_pad: float = CANDIDATE_PAD
    box_window: int = 5

    def __post_init__(self) -> None:
        if self.box_window < 1:
            raise ConfigError(f"box_window must be at least 1, got {self.box_window}")


@dataclass
class TrackSummary:
    """What :func:`track_folder` did: the labels and candidates of every (frame, view) and the
    files written."""

    manual: np.ndarray  # (N, V) bool
    valid: np.ndarray  # (N, V, P) bool: the joint has a candidate
    confidence: np.ndarray  # (N, V) bool
    files: list[Path]
    folder: Path  # OUTPUT/annot


def check_no_extra_views(images: Path, annot: Path, names: list[str]) -> None:
    """A ``CAM_<k>`` view under ``images`` without ``annot/CAM_<k>.pkl`` is an InputError."""
    if not images.is_dir():
        return
    for p in sorted(images.iterdir()):
        name = p.name if p.is_dir() else p.stem
        is_view = p.is_dir() or p.suffix.lower() in VIDEO_SUFFIXES
        if is_view and is_view_name(name) and name not in names:
            raise InputError(
                p, f"view {name} has frames but no annotation file {annot / (name + '.pkl')}"
            )


def track_folder(paths: TrackPaths, config: TrackConfig, progress: bool = True) -> TrackSummary:
    """Propagate the manual labels of the folder ``paths.input`` and write ``paths.output/annot``
    (see the module docstring). Bad input is an InputError before any tracking."""
    from mbw.models.flow import propagate
    from mbw.models.flow_backends import check_weights_file

    inp, out, flow = paths.input, paths.output, config.flow
    if flow.weights is not None:
        check_weights_file(flow.weights, "raft_small" if flow.backend == "raft_small" else "raft_large")

    annot = inp / "annot"
    zoo = load_zoo(annot)
    check_no_extra_views(inp / "images", annot, zoo.view_names)
    # views may differ in length (cameras started by hand, not yet synced: mbw sync uses these tracks)
    seq = MultiViewSequence.from_folder(inp / "images", view_names=zoo.view_names,
                                        offsets=[0] * len(zoo.view_names))
    lengths = [len(s) for s in seq.sources]
    if max(lengths) != zoo.num_frames:
        raise InputError(
            inp / "images",
            f"the longest video has {max(lengths)} frames but the annotations list {zoo.num_frames}",
        )
    manual = zoo.manual
    W_manual = np.where(manual[..., None, None], zoo.W_gt, np.nan).astype(np.float32)
    if len(set(lengths)) == 1:
        validate_labels(seq, zoo.W_gt, manual, annot)
        result = propagate(seq, W_manual, manual, flow, cache_dir=paths.cache_dir, progress=progress)
    else:  # each view on its own (flow never crosses views)
        W_all = np.full(W_manual.shape, np.nan, np.float32)
        fb, dist = np.full(W_manual.shape[:3], np.nan), np.full(manual.shape, np.inf)
        for v, (src, name) in enumerate(zip(seq.sources, seq.view_names, strict=True)):
            one = MultiViewSequence([src], [name])
            n = lengths[v]
            validate_labels(one, zoo.W_gt[:, v:v + 1], manual[:, v:v + 1], annot)
            part = propagate(one, W_manual[:n, v:v + 1], manual[:n, v:v + 1], flow,
                             cache_dir=paths.cache_dir, progress=progress)
            W_all[:n, v], fb[:n, v], dist[:n, v] = part.W[:, 0], part.fb_error[:, 0], part.distance[:, 0]
        result = TrackResult(W=W_all, fb_error=fb, distance=dist)
    sizes = np.array([seq.image_size(v) for v in range(seq.num_views)], np.float64)  # (V, 2)
    box = sequence_boxes(result.W, sizes, pad=config.box_pad, window=config.box_window, grow=None)
    valid = result.valid  # (N, V, P)
    confidence = manual | valid.all(-1)

    frames = copy.deepcopy(zoo.frames)
    for v, view in enumerate(frames):
        for i, f in enumerate(view):
            f[KEY_W_PRED] = result.W[i, v].astype(np.float64)
            f[KEY_CONFIDENCE] = bool(confidence[i, v])
            f[KEY_BBOX] = box[i, v].astype(np.float64)
    files = save_zoo(out / "annot", zoo.view_names, frames)
    return TrackSummary(manual=manual, valid=valid, confidence=confidence, files=list(files), folder=out / "annot")
