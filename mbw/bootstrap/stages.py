"""The stages of one bootstrap iteration, as plain functions with arrays in and arrays out.

The :class:`~mbw.bootstrap.callback.BootstrapCallback` calls these in order; none of them
knows about the others' internals, and none writes files.
"""

from __future__ import annotations

import numpy as np
from lightning.pytorch.loggers import Logger

from mbw.bootstrap.select import Candidate
from mbw.datamodules.base import MultiViewKeypointDataModule
from mbw.filters import FilterResult, FitContext, OutlierFilter
from mbw.io.ground_truth import GroundTruth
from mbw.labels import LabelSet, Source
from mbw.models.detector import KeypointDetector
from mbw.skeleton import Skeleton
from mbw.swaps import SwapConfig
from mbw.tracking import FlowConfig


def propagate_labels(dm: MultiViewKeypointDataModule, config: FlowConfig, cache_dir: str | None, progress: bool = True,
                     accelerator: str = "auto", devices: int | list[int] = 1) -> np.ndarray:
    """(N, V, P, 2) flow candidates from the manual labels of ``dm``, tracked on ``accelerator``/``devices``."""
    from mbw.models.flow import propagate

    assert dm.sequence is not None and dm.W_manual is not None and dm.manual is not None, "call dm.setup() first"
    return propagate(dm.sequence, dm.W_manual, dm.manual, config, cache_dir=cache_dir, progress=progress,
                     accelerator=accelerator, devices=devices).W


def score_candidates(prior: OutlierFilter, W: np.ndarray, source: Source | np.ndarray,
                     peak: np.ndarray | None = None, corrected: np.ndarray | None = None
                     ) -> tuple[Candidate, FilterResult]:
    """Score one candidate set (``source``: one, or (N, V) per sample) under a fitted outlier
    filter; ``peak`` (N, V, P) is the detector's heatmap peak of a detection set,
    ``corrected`` (N, V, P) bool the joints :func:`correct_swaps` exchanged."""
    res = prior.score(W)
    return Candidate(W=W, source=source, W_hat=res.W_hat, score=res.score, residual=res.residual,
                     accept=res.accept, threshold=float(res.threshold), peak=peak,
                     corrected=corrected), res


def predict_detector(model: KeypointDetector, dm: MultiViewKeypointDataModule, box: np.ndarray, batch_size: int,
                     progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Detector predictions on every sample of ``dm``: keypoints (N, V, P, 2) in pixels and
    their heatmap peak (N, V, P) in [0, 1]."""
    from mbw.inference import predict_keypoints
    from mbw.sequence import all_samples

    seq = dm.sequence
    assert seq is not None, "call dm.setup() first"
    return predict_keypoints(model, seq, all_samples(seq.num_frames, seq.num_views), box, batch_size=batch_size,
                             progress=progress)


def correct_swaps(W: np.ndarray, manual: np.ndarray, W_manual: np.ndarray, skeleton: Skeleton,
                  config: SwapConfig) -> tuple[np.ndarray, np.ndarray]:
    """Candidates ``W`` (N, V, P, 2) with left/right groups exchanged in single views where the
    other views (manual labels included) say so (:func:`mbw.swaps.correct_swaps`).

    Returns the corrected candidates (the manual samples left as they were in ``W``) and
    (N, V, P) bool: the joint took its twin's place in that view.
    """
    from mbw.swaps import correct_swaps as _correct

    man = np.asarray(manual, bool)
    if not config.enabled or not skeleton.pairs:
        return W, np.zeros(W.shape[:3], bool)
    res = _correct(np.where(man[..., None, None], W_manual, W), skeleton.pairs, skeleton.bones, fixed=man,
                   config=config)
    return np.where(man[..., None, None], W, res.W).astype(W.dtype), res.exchanged & ~man[..., None]


def fit_filter(template: OutlierFilter, W: np.ndarray, trusted: np.ndarray,
               ground_truth: GroundTruth | None = None, logger: Logger | None = None,
               accelerator: str | None = None, devices: int | list[int] = 1) -> OutlierFilter:
    """A fresh copy of the outlier filter ``template`` (``bootstrap.filter``: the shape prior, the
    method, or a baseline of :mod:`mbw.filters`) trained on ``W`` (N, V, P, 2) whose ``trusted``
    (N, V) samples are labels; ``template`` is left as it was.

    The copy gets what the run knows (:class:`~mbw.filters.FitContext`): ``logger`` for a training
    curve, ``accelerator``/``devices`` (the bootstrap loop passes its own trainer's device; None
    keeps the filter's own) and the cameras of ``ground_truth`` (a synthetic scene's, for
    :class:`~mbw.filters.TriangulationFilter`).
    """
    context = FitContext(logger=logger, accelerator=accelerator, devices=devices,
                         proj=None if ground_truth is None else ground_truth.proj)
    return template.for_run(context).fit(W, trusted)


def in_bone_units(labels: LabelSet, skeleton: Skeleton) -> LabelSet:
    """``labels`` with ``S`` in a unit where its median bone length is 1 (the prior's 3D is up to a
    similarity; this gives it a unit a user can read, whatever the pixels). A skeleton without
    bones: the median distance of a joint to its frame's centroid is 1."""
    from mbw.metrics import median_bone_length, median_spread

    out = labels.copy()
    unit = median_bone_length(out.S, skeleton.bones) if skeleton.bones else median_spread(out.S)
    if np.isfinite(unit) and unit > 0:
        out.S = (out.S / unit).astype(np.float32)
    return out


def lift(prior: OutlierFilter, labels: LabelSet) -> tuple[LabelSet, np.ndarray | None]:
    """``labels`` with ``S`` (3D per frame) from the prior, upright where the prior has cameras
    (:meth:`mbw.filters.FilterResult.upright`), and the prior's code per frame."""
    res = prior.score(labels.W).upright()
    out = labels.copy()
    if res.S is not None:
        out.S = res.S.astype(np.float32)
    return out, res.code
