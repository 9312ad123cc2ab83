"""FlowPropagation: the LightningModule that propagates manual labels with optical flow.

Run through ``trainer.predict`` over a DataLoader of work items, one item per (view, segment)
(see :func:`mbw.tracking.plan_segments`). A batch of segments is advanced in lockstep: at each
step the backend tracks every segment's alive joints one frame further, with the forward-backward
check, so a batched backend (RAFT on GPU) sees several frame pairs at once. Frames are decoded
from the sequence on demand and kept prepared in a small LRU store. The merge of the forward and
backward tracks is pure numpy (:func:`mbw.tracking.merge_tracks`).

:func:`propagate` runs the whole stage from a :class:`~mbw.tracking.FlowConfig`; the bootstrap loop (``mbw fit``,
``bootstrap.flow``) and ``mbw track`` share that config, so every setting is reachable from both.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mbw.flow_cache import TrackCache
from mbw.models.flow_backends import FlowBackend, TrackRequest, build_backend, patch_ncc
from mbw.tracking import (
    FlowConfig,
    FrameSequence,
    Segment,
    SegmentTrack,
    StepResult,
    TrackResult,
    merge_tracks,
    plan_segments,
    run_chains,
)

#: one work item: the segment and its starting points (P, 2) (the manual label)
WorkItem = tuple[Segment, np.ndarray]


class SegmentDataset(Dataset):
    """Work items (segment, start points (P, 2)) for ``trainer.predict``."""

    def __init__(self, segments: Sequence[Segment], W_manual: np.ndarray) -> None:
        self.segments = list(segments)
        self.W_manual = np.asarray(W_manual, np.float32)  # (N, V, P, 2)

    def __len__(self) -> int:
        return len(self.segments)

    def __getitem__(self, i: int) -> WorkItem:
        s = self.segments[i]
        return s, self.W_manual[s.start, s.view].copy()


def collate_items(items: list[WorkItem]) -> list[WorkItem]:
    """Keep a batch as a list of work items (segments differ in length and view)."""
    return list(items)


class FlowPropagation(L.LightningModule):
    """Propagate labels through ``seq`` along segments with a flow backend (see module docstring).

    ``backend`` is ``lk`` | ``dis`` | ``raft`` | ``raft_large`` | ``raft_small``; ``weights`` a
    local RAFT file (None: random RAFT weights, or no weights for OpenCV backends);
    ``fb_threshold`` the per-step forward-backward tolerance in pixels; ``min_ncc`` the least
    normalised cross-correlation between a joint's patches (``2 * ncc_radius + 1`` px) on
    consecutive frames (catches occluders that the flow follows consistently; None disables);
    ``backend_options`` extra keyword arguments of the backend (e.g. ``{"win_size": 15}``).
    """

    def __init__(
        self,
        seq: FrameSequence | None = None,
        backend: str = "lk",
        fb_threshold: float = 2.0,
        weights: str | os.PathLike | None = None,
        max_distance: int | None = None,
        backend_options: dict[str, Any] | None = None,
        min_ncc: float | None = 0.8,
        ncc_radius: int = 7,
        frame_store: int = 32,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=["seq"])
        if fb_threshold <= 0:
            raise ValueError(f"fb_threshold must be > 0 pixels, got {fb_threshold}")
        self.seq = seq
        self.fb_threshold = float(fb_threshold)
        self.min_ncc = None if min_ncc is None else float(min_ncc)
        self.ncc_radius = int(ncc_radius)
        self.max_distance = max_distance
        self.backend: FlowBackend = build_backend(
            backend, None if weights is None else os.fspath(weights), **(backend_options or {})
        )
        model = getattr(self.backend, "model", None)
        # register a torch model so Lightning moves it to the accelerator
        self.flow_net = model if isinstance(model, torch.nn.Module) else None
        self._frames: OrderedDict[tuple[int, int], Any] = OrderedDict()
        self._frame_store = int(frame_store)
        self.frames_decoded = 0

    # -- frames ----------------------------------------------------------------------------
    def prepared(self, view: int, index: int) -> Any:
        """The backend's prepared form of frame ``index`` of ``view`` (LRU-cached)."""
        key = (view, index)
        item = self._frames.get(key)
        if item is not None:
            self._frames.move_to_end(key)
            return item
        if self.seq is None:
            raise RuntimeError("FlowPropagation has no sequence; pass seq= or set .seq")
        item = self.backend.prepare(self.seq.frame(view, index))
        self.frames_decoded += 1
        self._frames[key] = item
        while len(self._frames) > self._frame_store:
            self._frames.popitem(last=False)
        return item

    def step(self, requests: list[tuple[int, int, int, np.ndarray]]) -> list[StepResult]:
        """Track (view, from, to, points (A, 2)) requests with the forward-backward check."""
        batch = [
            TrackRequest(self.prepared(v, a), self.prepared(v, b), pts, key=(v, a, b))
            for v, a, b, pts in requests
        ]
        results = self.backend.track(batch)
        if self.min_ncc is not None:
            for req, (new, _, ok) in zip(batch, results, strict=True):
                idx = np.flatnonzero(ok)
                if idx.size == 0:
                    continue
                score = patch_ncc(
                    self.backend.gray(req.src),
                    self.backend.gray(req.dst),
                    np.asarray(req.points, np.float32)[idx],
                    new[idx],
                    self.ncc_radius,
                )
                bad = idx[score < self.min_ncc]
                ok[bad] = False
                new[bad] = np.nan
        return results

    # -- lightning -------------------------------------------------------------------------
    def transfer_batch_to_device(
        self, batch: list[WorkItem], device: torch.device, dataloader_idx: int
    ) -> list[WorkItem]:
        return batch  # numpy work items; frames move to the device inside the backend

    def on_predict_start(self) -> None:
        self.backend.to(self.device)

    def predict_step(self, batch: list[WorkItem], batch_idx: int = 0) -> list[SegmentTrack]:
        return run_chains([s for s, _ in batch], [p for _, p in batch], self.step, self.fb_threshold)

    def forward(self, batch: list[WorkItem]) -> list[SegmentTrack]:
        return self.predict_step(batch)


def run_propagation(
    module: FlowPropagation,
    W_manual: np.ndarray,
    manual: np.ndarray,
    batch_size: int = 8,
    progress: bool = True,
    reach_labels: bool = False,
    accelerator: str = "auto",
    devices: int | list[int] = 1,
) -> list[SegmentTrack]:
    """Plan the segments of ``manual`` (N, V) and track them with ``trainer.predict`` on
    ``accelerator`` and ``devices`` (the bootstrap loop passes its own trainer's device)."""
    segments = plan_segments(manual, module.max_distance, reach_labels=reach_labels)
    if not segments:
        return []
    # a lockstep batch touches 2 frames per segment per step; keep two steps' worth
    module._frame_store = max(module._frame_store, 4 * int(batch_size) + 4)
    loader = DataLoader(
        SegmentDataset(segments, W_manual),
        batch_size=max(int(batch_size), 1),
        shuffle=False,
        num_workers=0,
        collate_fn=collate_items,
    )
    quiet = logging.getLogger("lightning.pytorch")
    level = quiet.level
    quiet.setLevel(logging.WARNING)
    try:
        with warnings.catch_warnings():
            # lightning's own pytree helper warns about a torch deprecation on every predict
            warnings.filterwarnings("ignore", message=".*LeafSpec.*")
            trainer = L.Trainer(
                logger=False,
                enable_progress_bar=progress,
                enable_checkpointing=False,
                enable_model_summary=False,
                accelerator=accelerator,
                devices=devices,
            )
            outputs = trainer.predict(module, loader)
    finally:
        quiet.setLevel(level)
    return [t for batch in outputs or [] for t in batch]


def propagate(
    seq: FrameSequence,
    W_manual: np.ndarray,
    manual: np.ndarray,
    config: FlowConfig | None = None,
    *,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    accelerator: str = "auto",
    devices: int | list[int] = 1,
    backend_options: dict | None = None,
) -> TrackResult:
    """Propagate the manual labels of every view through ``seq`` with optical flow.

    ``W_manual`` (N, V, P, 2) holds the labels on the frames where ``manual`` (N, V) is True;
    ``config`` says how (:class:`FlowConfig`). With ``cache_dir`` (and ``config.cache``) the result
    is stored on disk keyed by the frames' identity, the labels and the settings, and a later
    identical call loads it instead of recomputing. ``backend_options`` are extra keyword
    arguments of the backend (e.g. ``{"win_size": 15}``).
    """
    cfg = config or FlowConfig()
    W_manual, manual = np.asarray(W_manual, np.float32), np.asarray(manual, bool)
    if W_manual.ndim != 4 or W_manual.shape[-1] != 2 or W_manual.shape[:2] != (seq.num_frames, seq.num_views):
        raise ValueError(f"W_manual must be (frames, views, P, 2) = ({seq.num_frames}, {seq.num_views}, P, 2), "
                         f"got {W_manual.shape}")
    if manual.shape != W_manual.shape[:2]:
        raise ValueError(f"manual must be (N, V) = {W_manual.shape[:2]}, got {manual.shape}")
    if cfg.merge not in ("error", "blend"):
        raise ValueError(f"merge must be 'error' or 'blend', got {cfg.merge!r}")
    module = FlowPropagation(
        seq, backend=cfg.backend, fb_threshold=cfg.fb_threshold, weights=cfg.weights,
        max_distance=cfg.max_distance, backend_options=backend_options, min_ncc=cfg.min_ncc,
        ncc_radius=cfg.ncc_radius,
    )
    cache = None
    if cache_dir is not None and cfg.cache:
        settings = {
            "backend": module.backend.cache_settings(),
            "fb_threshold": float(cfg.fb_threshold),
            "max_distance": cfg.max_distance,
            "merge": cfg.merge,
            "min_ncc": module.min_ncc,
            "agree": cfg.agree,
            "drift": cfg.drift,
            "drift_gate": cfg.drift_gate,
            "ncc_radius": module.ncc_radius,
        }
        cache = TrackCache(os.fspath(cache_dir), seq, W_manual, manual, settings)
        hit = cache.load()
        if hit is not None:
            return hit
    reach = cfg.drift is not None or cfg.drift_gate is not None
    tracks = run_propagation(module, W_manual, manual, batch_size=cfg.batch_size, progress=progress,
                             reach_labels=reach, accelerator=accelerator, devices=devices)
    result = merge_tracks(tracks, W_manual, manual, merge=cfg.merge, agree=cfg.agree, drift=cfg.drift,
                          drift_gate=cfg.drift_gate)
    if cache is not None:
        cache.save(result)
    return result
