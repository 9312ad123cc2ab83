"""Label propagation logic: segments between manual labels, chained checked tracking, merging.

Pure numpy. From every manual label of a view, a *forward* segment runs to the frame before the
next manual label (or to the last frame) and a *backward* segment runs to the frame after the
previous manual label (or to frame 0). Each step ``i -> i+1`` of a segment is tracked by a
backend (:mod:`mbw.models.flow_backends`) with a forward-backward check per joint; a joint
whose check fails (error above ``fb_threshold`` pixels, tracker status off, or point outside the
image, or its image patch changing between the two frames: see ``min_ncc``) is lost for the rest
of that segment (drift is never resurrected). Where a forward and a
backward segment both reach a frame, each joint keeps the track with the lower *accumulated*
forward-backward error (``merge="error"``) or a distance-weighted blend (``merge="blend"``).

Nothing here imports the rest of mbw: :func:`mbw.models.flow.propagate` is the entry point the
bootstrap loop and ``mbw track`` (:mod:`mbw.folder_tracking`) call; it runs the
:class:`mbw.models.flow.FlowPropagation` LightningModule through ``trainer.predict`` and merges
its tracks with :func:`merge_tracks`.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from mbw.boxes import box_diagonal
from mbw.errors import ConfigError

#: values of :attr:`TrackResult.direction`
DIR_NONE, DIR_FORWARD, DIR_BACKWARD, DIR_BLEND, DIR_MANUAL = 0, 1, 2, 3, 4


class FrameSequence(Protocol):
    """What propagation needs of :class:`mbw.sequence.MultiViewSequence`."""

    @property
    def num_views(self) -> int: ...

    @property
    def num_frames(self) -> int: ...

    def frame(self, view: int, index: int) -> np.ndarray: ...

    def image_size(self, view: int) -> tuple[int, int]: ...


@dataclass
class FlowConfig:
    """Label propagation by optical flow (``mbw fit``'s iteration 0 and ``mbw track``).

    Args:
        backend: ``lk`` (OpenCV pyramidal Lucas-Kanade, the default), ``dis`` (OpenCV DIS dense
            flow), ``raft`` / ``raft_large`` or ``raft_small`` (torchvision RAFT).
        weights: RAFT weights file (a local path; nothing is downloaded); unused by OpenCV.
        fb_threshold: per-step forward-backward tolerance, pixels.
        min_ncc: patch check: lose a joint whose image patch correlates below this between
            consecutive frames (an occluder the flow follows consistently; None: off).
        ncc_radius: half-size of that patch, pixels.
        max_distance: do not track further than this many frames from a manual label.
        merge: where forward and backward tracks meet: ``error`` (the lower accumulated
            forward-backward error) or ``blend`` (distance-weighted).
        agree: drop a joint that both directions reach when the two tracks disagree by more
            than this fraction of the keypoint diagonal (None: off).
        drift: ``linear`` removes a track's arrival error at the next label linearly along it;
            None keeps tracks as they are.
        drift_gate: drop a track whose arrival error exceeds this fraction of the keypoint
            diagonal (None: off).
        batch_size: segments tracked in lockstep.
        cache: cache tracks (under the run directory in ``fit``), so a rerun does not recompute them.
    """

    backend: Literal["lk", "dis", "raft", "raft_large", "raft_small"] = "lk"
    weights: str | None = None
    fb_threshold: float = 2.0
    min_ncc: float | None = 0.8
    ncc_radius: int = 7
    max_distance: int | None = None
    merge: Literal["error", "blend"] = "error"
    agree: float | None = None
    drift: Literal["linear"] | None = "linear"
    drift_gate: float | None = None
    batch_size: int = 8
    cache: bool = True

    def __post_init__(self) -> None:
        """Settings that cannot work are a :class:`~mbw.errors.ConfigError` here, when the config
        is read (``mbw fit`` and ``mbw track`` alike), before any work."""
        if self.backend.startswith("raft") and self.weights is None:
            raise ConfigError(f"flow backend {self.backend!r} needs weights: a local RAFT .pth file "
                              "(fit: bootstrap.flow.weights, track: --weights); nothing is downloaded")
        if self.weights is not None and not self.backend.startswith("raft"):
            raise ConfigError(f"flow weights only apply to RAFT, not to backend {self.backend!r}")
        if not self.fb_threshold > 0:
            raise ConfigError(f"flow fb_threshold must be > 0 pixels, got {self.fb_threshold}")


@dataclass
class Segment:
    """One chained track: from manual frame ``start`` of ``view`` to ``stop`` (inclusive)."""

    view: int
    start: int
    stop: int

    @property
    def step(self) -> int:
        """+1 forward in time, -1 backward."""
        return 1 if self.stop > self.start else -1

    @property
    def length(self) -> int:
        """Number of frames reached (``start`` excluded)."""
        return abs(self.stop - self.start)

    def frames(self) -> np.ndarray:
        """(length + 1,) frame indices from ``start`` to ``stop``."""
        return np.arange(self.start, self.stop + self.step, self.step)


@dataclass
class SegmentTrack:
    """The result of one segment, for frames ``segment.frames()[1:]``.

    ``W`` (L, P, 2) NaN where lost; ``error`` (L, P) accumulated forward-backward error in
    pixels (NaN where lost); ``step_error`` (L, P) the error of that step alone.
    """

    segment: Segment
    W: np.ndarray
    error: np.ndarray
    step_error: np.ndarray


@dataclass
class TrackResult:
    """Propagated candidates for every (frame, view).

    ``W`` (N, V, P, 2): candidates, NaN where the check failed or no track reached; manual
    frames hold the manual labels exactly. ``fb_error`` (N, V, P): accumulated forward-backward
    error (pixels) of the kept track (0 on manual labels, NaN where unknown). ``distance``
    (N, V) float: frames to the nearest manual label of that view (inf if the view has none).
    ``direction`` (N, V, P) int8: ``DIR_*`` code of where each candidate came from.
    """

    W: np.ndarray
    fb_error: np.ndarray
    distance: np.ndarray
    direction: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """(N, V, P) bool: the joint has a candidate."""
        return np.isfinite(self.W).all(-1)


# -- segments --------------------------------------------------------------------------------
def manual_frames(manual: np.ndarray, view: int) -> np.ndarray:
    """Sorted frame indices of the manual labels of ``view`` (``manual`` is (N, V) bool)."""
    return np.flatnonzero(np.asarray(manual, bool)[:, view])


def plan_segments(
    manual: np.ndarray, max_distance: int | None = None, reach_labels: bool = False
) -> list[Segment]:
    """All forward and backward segments for ``manual`` (N, V) bool, view by view.

    Forward and backward segments of the same gap are listed next to each other so that a
    batch holds both (dense backends then reuse the flow of each frame pair). With
    ``reach_labels`` a segment between two labels runs onto the other label's frame, so that
    its arrival can be compared with that label (see :func:`merge_tracks`, ``drift``).
    """
    end = 0 if reach_labels else 1
    manual = np.asarray(manual, bool)
    n, v = manual.shape
    out: list[Segment] = []
    for view in range(v):
        m = manual_frames(manual, view)
        if m.size == 0:
            continue
        # backward from the first label to frame 0
        if m[0] > 0:
            out.append(_capped(Segment(view, int(m[0]), 0), max_distance))
        for a, b in zip(m[:-1], m[1:], strict=True):
            if b - a <= 1:
                continue
            out.append(_capped(Segment(view, int(a), int(b) - end), max_distance))
            out.append(_capped(Segment(view, int(b), int(a) + end), max_distance))
        if m[-1] < n - 1:
            out.append(_capped(Segment(view, int(m[-1]), n - 1), max_distance))
    return [s for s in out if s.length > 0]


def _capped(seg: Segment, max_distance: int | None) -> Segment:
    if max_distance is None or seg.length <= max_distance:
        return seg
    return Segment(seg.view, seg.start, seg.start + seg.step * max(int(max_distance), 0))


def distance_to_manual(manual: np.ndarray) -> np.ndarray:
    """(N, V) float32: frames to the nearest manual label of each view (inf if none)."""
    manual = np.asarray(manual, bool)
    n, v = manual.shape
    out = np.full((n, v), np.inf, np.float32)
    idx = np.arange(n)
    for view in range(v):
        m = manual_frames(manual, view)
        if m.size:
            out[:, view] = np.abs(idx[:, None] - m[None, :]).min(1)
    return out


# -- chained tracking ------------------------------------------------------------------------
#: one checked step for one segment: (points (P,2) to track, frame from, frame to) ->
#: (new points (P,2), forward-backward error (P,), ok (P,) bool)
StepResult = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass
class ChainState:
    """The running state of one segment: current points, alive mask, accumulated error."""

    segment: Segment
    points: np.ndarray  # (P, 2)
    alive: np.ndarray  # (P,) bool
    error: np.ndarray  # (P,) accumulated error
    W: np.ndarray  # (L, P, 2) output
    acc: np.ndarray  # (L, P)
    step_error: np.ndarray  # (L, P)
    t: int = 0  # steps done

    @classmethod
    def start(cls, segment: Segment, points: np.ndarray) -> ChainState:
        points = np.asarray(points, np.float32).reshape(-1, 2)
        p = points.shape[0]
        length = segment.length
        return cls(
            segment=segment,
            points=points.copy(),
            alive=np.all(np.isfinite(points), axis=-1),
            error=np.zeros(p, np.float32),
            W=np.full((length, p, 2), np.nan, np.float32),
            acc=np.full((length, p), np.nan, np.float32),
            step_error=np.full((length, p), np.nan, np.float32),
        )

    @property
    def done(self) -> bool:
        return self.t >= self.segment.length or not self.alive.any()

    def pair(self) -> tuple[int, int]:
        """(frame from, frame to) of the next step."""
        a = self.segment.start + self.segment.step * self.t
        return a, a + self.segment.step

    def advance(
        self, new_points: np.ndarray, fb_error: np.ndarray, ok: np.ndarray, fb_threshold: float
    ) -> None:
        """Apply one checked step for the alive joints (arrays are (A, ...) over alive joints)."""
        idx = np.flatnonzero(self.alive)
        new_points = np.asarray(new_points, np.float32).reshape(-1, 2)
        fb_error = np.asarray(fb_error, np.float32).reshape(-1)
        passed = np.asarray(ok, bool).reshape(-1) & np.isfinite(new_points).all(-1)
        passed &= np.isfinite(fb_error) & (fb_error <= fb_threshold)
        self.step_error[self.t, idx] = fb_error
        keep = idx[passed]
        self.alive[idx[~passed]] = False
        self.points[idx[~passed]] = np.nan
        self.points[keep] = new_points[passed]
        self.error[keep] += fb_error[passed]
        self.W[self.t, keep] = self.points[keep]
        self.acc[self.t, keep] = self.error[keep]
        self.t += 1

    def result(self) -> SegmentTrack:
        return SegmentTrack(self.segment, self.W, self.acc, self.step_error)


def run_chains(
    segments: Sequence[Segment],
    starts: Sequence[np.ndarray],
    step: Callable[[list[tuple[int, int, int, np.ndarray]]], list[StepResult]],
    fb_threshold: float,
) -> list[SegmentTrack]:
    """Run ``segments`` in lockstep; ``step`` tracks a batch of (view, from, to, points (A,2)).

    ``starts[k]`` (P, 2) are the points of segment ``k`` on its start frame (NaN rows are not
    tracked). Only alive joints are passed to ``step``.
    """
    states = [ChainState.start(s, p) for s, p in zip(segments, starts, strict=True)]
    while True:
        active = [st for st in states if not st.done]
        if not active:
            break
        requests = []
        for st in active:
            a, b = st.pair()
            requests.append((st.segment.view, a, b, st.points[st.alive]))
        results = step(requests)
        for st, (pts, err, ok) in zip(active, results, strict=True):
            st.advance(pts, err, ok, fb_threshold)
    return [st.result() for st in states]


# -- merging ---------------------------------------------------------------------------------
def _arrival_corrected(W: np.ndarray, label: np.ndarray, drift: str | None, gate: float | None) -> np.ndarray:
    """``W`` (L, P, 2) of a track whose last frame carries ``label`` (P, 2), drift handled."""
    W = W.copy()
    err = W[-1] - label  # (P, 2) arrival error, NaN where lost or unlabeled
    known = np.isfinite(err).all(-1)
    if gate is not None:
        scale = box_diagonal(label)
        with np.errstate(invalid="ignore"):
            bad = known & ~(np.linalg.norm(err, axis=-1) <= gate * scale)
        W[:, bad] = np.nan
        known &= ~bad
    if drift == "linear" and len(W):
        frac = (np.arange(1, len(W) + 1, dtype=np.float32) / len(W))[:, None, None]  # (L, 1, 1)
        W[:, known] -= frac * err[known][None]
    return W


def merge_tracks(
    tracks: Sequence[SegmentTrack],
    W_manual: np.ndarray,
    manual: np.ndarray,
    merge: str = "error",
    agree: float | None = None,
    drift: str | None = None,
    drift_gate: float | None = None,
) -> TrackResult:
    """Combine segment tracks into one :class:`TrackResult` (see module docstring).

    ``merge="error"`` keeps, per joint, the direction with the lower accumulated error;
    ``merge="blend"`` averages both with weights inversely proportional to the distance (in
    frames) from each track's label. With ``agree`` (a fraction), a joint that both directions
    reach is dropped when the two disagree by more than ``agree`` times the diagonal of the
    sample's keypoint extent (one of them has drifted, and nothing tells which). Tracks that
    reach the next label (``plan_segments(..., reach_labels=True)``) measure their drift there:
    ``drift="linear"`` subtracts the arrival error linearly in time (0 at the start label, all
    of it at the arrival), and ``drift_gate`` (a fraction of the label's keypoint diagonal)
    drops a joint's track whose arrival error is larger. Manual frames keep ``W_manual`` exactly.
    """
    if drift not in (None, "linear"):
        raise ValueError(f"drift must be None or 'linear', got {drift!r}")
    if merge not in ("error", "blend"):
        raise ValueError(f"merge must be 'error' or 'blend', got {merge!r}")
    W_manual = np.asarray(W_manual, np.float32)
    manual = np.asarray(manual, bool)
    n, v, p, _ = W_manual.shape
    # per direction: candidates, accumulated error, distance from the label
    Wd = np.full((2, n, v, p, 2), np.nan, np.float32)
    Ed = np.full((2, n, v, p), np.nan, np.float32)
    Dd = np.full((2, n, v), np.inf, np.float32)
    for tr in tracks:
        s = tr.segment
        d = 0 if s.step > 0 else 1
        frames = s.frames()[1:]
        track_W = tr.W
        if manual[s.stop, s.view] and (drift is not None or drift_gate is not None):
            track_W = _arrival_corrected(tr.W, W_manual[s.stop, s.view], drift, drift_gate)
        Wd[d, frames, s.view] = track_W
        Ed[d, frames, s.view] = tr.error
        Dd[d, frames, s.view] = np.abs(frames - s.start)
    ok = np.isfinite(Wd).all(-1) & np.isfinite(Ed)  # (2, N, V, P)
    if agree is not None:
        both_ok = ok[0] & ok[1]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # joints neither direction reached
            scale = box_diagonal(np.nanmean(Wd, axis=0))  # (N, V)
            gap = np.linalg.norm(Wd[0] - Wd[1], axis=-1)  # (N, V, P)
            disagree = both_ok & ~(gap <= agree * scale[..., None])
        ok &= ~disagree[None]
    W = np.full((n, v, p, 2), np.nan, np.float32)
    E = np.full((n, v, p), np.nan, np.float32)
    direction = np.zeros((n, v, p), np.int8)
    only_f = ok[0] & ~ok[1]
    only_b = ok[1] & ~ok[0]
    both = ok[0] & ok[1]
    W[only_f], E[only_f], direction[only_f] = Wd[0][only_f], Ed[0][only_f], DIR_FORWARD
    W[only_b], E[only_b], direction[only_b] = Wd[1][only_b], Ed[1][only_b], DIR_BACKWARD
    if merge == "error":
        take_f = both & (Ed[0] <= Ed[1])
        take_b = both & ~(Ed[0] <= Ed[1])
        W[take_f], E[take_f], direction[take_f] = Wd[0][take_f], Ed[0][take_f], DIR_FORWARD
        W[take_b], E[take_b], direction[take_b] = Wd[1][take_b], Ed[1][take_b], DIR_BACKWARD
    else:
        df = np.broadcast_to(Dd[0][..., None], (n, v, p))
        db = np.broadcast_to(Dd[1][..., None], (n, v, p))
        with np.errstate(invalid="ignore"):  # inf / inf where a direction is absent
            wf = np.where(both, db / np.maximum(df + db, 1e-9), 0.0)  # closer label -> larger weight
        blend_w = wf[..., None] * Wd[0] + (1 - wf[..., None]) * Wd[1]
        blend_e = wf * Ed[0] + (1 - wf) * Ed[1]
        W[both], E[both], direction[both] = blend_w[both], blend_e[both], DIR_BLEND
    # manual frames: the labels exactly
    W[manual] = W_manual[manual]
    E[manual] = np.where(np.isfinite(W_manual[manual]).all(-1), 0.0, np.nan)
    direction[manual] = np.where(np.isfinite(W_manual[manual]).all(-1), DIR_MANUAL, DIR_NONE)
    return TrackResult(W=W, fb_error=E, distance=distance_to_manual(manual), direction=direction)
