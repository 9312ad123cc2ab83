"""BootstrapCallback: runs the MBW iterations around the detector's training.

``trainer.fit(detector, datamodule)`` trains the detector for ``iterations x
epochs_per_iteration`` epochs. This callback

* before the first epoch (iteration 0): trains the shape prior on the manual labels, propagates
  them through the video with optical flow, scores, filters and denoises the tracks and hands the
  resulting labeled set to the DataModule;
* after every ``epochs_per_iteration`` epochs (iterations 1..K): restores the detector weights
  that did best on the held-out labels, predicts every sample, retrains the prior on the labeled
  set, scores the detections (and the previous labels), selects, and rebuilds the labeled set,
  so the next epoch's dataloaders see it;
* after the last iteration: writes the final labels, the detector checkpoint, the frames to label
  next and the report.

The stages themselves live in :mod:`mbw.bootstrap.stages` and :mod:`mbw.bootstrap.select`; this
class only orders them, saves their results and logs. Each completed iteration is saved under
``<run>/iterations/iter_XX/``, and the callback's state (the last completed iteration) travels in
Lightning's checkpoints, so ``mbw fit --resume`` continues after the last completed iteration.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib
import os
import time
from pathlib import Path
from typing import Any, Literal, cast, get_type_hints

import lightning as L
import numpy as np
from jsonargparse import lazy_instance
from lightning.pytorch.utilities import rank_zero_info

from mbw import interrupts
from mbw.best_weights import BestWeights
from mbw.bootstrap import outputs
from mbw.bootstrap.child_logger import ChildLogger
from mbw.bootstrap.select import SelectConfig, final_trust, select_labels
from mbw.bootstrap.stages import (
    correct_swaps,
    fit_filter,
    in_bone_units,
    lift,
    predict_detector,
    propagate_labels,
    score_candidates,
)
from mbw.boxes import BoxConfig, label_boxes
from mbw.datamodules.base import MultiViewKeypointDataModule
from mbw.errors import ConfigError, InputError
from mbw.evaluation import reference_bone
from mbw.filters import OutlierFilter
from mbw.io.checkpoint import load_checkpoint
from mbw.labels import JointState, LabelSet, Source
from mbw.models.detector import KeypointDetector
from mbw.prior import ShapePriorFilter
from mbw.run_dir import RunDir
from mbw.swaps import SwapConfig
from mbw.tracking import FlowConfig

#: the loop's defaults, every value visible in ``--print_config`` and the saved config.yaml. The
#: loop's flow is strict: iteration 0 only seeds the detector, so it keeps few, precise tracks
#: (``mbw track``, whose tracks are the product, keeps :class:`FlowConfig`'s own defaults).
LOOP_FLOW = FlowConfig(fb_threshold=0.5, min_ncc=0.9, max_distance=8)
_SELECT, _BOXES, _SWAPS = SelectConfig(), BoxConfig(), SwapConfig()
#: the shape prior with the code's defaults (lazy: jsonargparse prints and saves its settings)
_FILTER = lazy_instance(ShapePriorFilter)


def _build(cls: Any, values: dict[str, Any]) -> Any:
    """``cls(**values)`` for a dataclass, its dataclass fields built the same way."""
    hints = get_type_hints(cls)
    return cls(**{k: _build(hints[k], v) if dataclasses.is_dataclass(hints.get(k)) and isinstance(v, dict) else v
                  for k, v in values.items() if not k.startswith("__")})  # jsonargparse's __path__


class BootstrapCallback(L.Callback):
    """Coordinates flow, shape prior and detector over K bootstrap iterations.

    Args:
        iterations: K, the number of detector iterations after the flow iteration.
        epochs_per_iteration: detector epochs per iteration (the trainer's ``max_epochs`` is set
            to ``iterations * epochs_per_iteration``).
        filter: the outlier filter (an :class:`~mbw.filters.OutlierFilter`: ``class_path`` and its
            own ``init_args``), refitted every iteration: the MV-NRSfM shape prior
            (:class:`~mbw.prior.ShapePriorFilter`, the method; its settings are
            ``init_args.config``, a :class:`~mbw.prior.PriorConfig`, and the CPU configs take the
            smaller prior of ``conf/parts/prior_small.yaml``) or a baseline for comparison
            (``mbw.filters.TomasiKanadeFilter``, ``MultiViewPCAFilter``, ``LowRankFilter``,
            ``TriangulationFilter``: known cameras, synthetic scenes only, ``PassThroughFilter``).
        flow: flow propagation settings (default :data:`LOOP_FLOW`).
        select: how candidates become labels (revoke, denoise, ...).
        boxes: box padding and smoothing.
        swaps: the left/right swap correction of every iteration's candidates, before the prior
            is fitted and selects (:mod:`mbw.swaps`).
        predict_batch_size: detector inference batch size.
        monitor: the validation metric that picks each iteration's detector weights (the epoch
            that does best on the held-out labels); ``val/pck`` (PCK at the detector's threshold).
        monitor_mode: ``max`` or ``min``: whether a higher or lower ``monitor`` is better.
        report: write ``report/`` (PNGs and a short labeled video per view) at the end.
        report_video_frames: frames in each report video.
    """

    def __init__(
        self,
        iterations: int = 2,
        epochs_per_iteration: int = 5,
        filter: OutlierFilter = _FILTER,
        flow: FlowConfig = LOOP_FLOW,
        select: SelectConfig = _SELECT,
        boxes: BoxConfig = _BOXES,
        swaps: SwapConfig = _SWAPS,
        predict_batch_size: int = 64,
        monitor: str = "val/pck",
        monitor_mode: Literal["max", "min"] = "max",
        report: bool = True,
        report_video_frames: int = 120,
    ) -> None:
        super().__init__()
        if iterations < 0 or epochs_per_iteration < 1:
            raise ValueError("iterations must be >= 0 and epochs_per_iteration >= 1")
        self.iterations = iterations
        self.epochs_per_iteration = epochs_per_iteration
        self.filter = filter  # a template: each iteration fits a fresh copy (OutlierFilter.for_run)
        # copies: the defaults above are shared module-level instances
        self.flow_config = copy.deepcopy(flow)
        self.select_config = copy.deepcopy(select)
        self.box_config = copy.deepcopy(boxes)
        self.swap_config = copy.deepcopy(swaps)
        self.predict_batch_size = predict_batch_size
        self.monitor = monitor
        self.monitor_mode = monitor_mode
        self.report = report
        self.report_video_frames = report_video_frames
        self.completed = -1  # last completed iteration
        self.resume = False  # set by the CLI for --resume
        self.resume_from: str | None = None  # the checkpoint it resumes from, if there is one
        self.history: list[dict[str, Any]] = []
        #: the iteration's best detector weights, by (monitor as "lower is better", tie-break)
        self._best = BestWeights(worst=(float("inf"), float("inf")))
        self._train_started: float | None = None  # when the iteration's detector training began

    @classmethod
    def check_settings(cls, settings: dict[str, Any]) -> None:
        """Build the dataclass sections (``flow``, ``select``, ...) and the ``filter`` (its
        ``class_path`` with its ``init_args``) of ``settings`` (this class's arguments as plain
        values, e.g. a parsed ``bootstrap:`` section), so that their own checks run (a
        :class:`~mbw.errors.ConfigError` naming the section) before the data or the detector is
        built."""
        hints = get_type_hints(cls.__init__)
        for name, value in settings.items():
            if dataclasses.is_dataclass(hints.get(name)) and isinstance(value, dict):
                try:
                    _build(hints[name], value)
                except ConfigError as exc:
                    raise ConfigError(f"bootstrap.{name}: {exc}") from None
            elif isinstance(value, dict) and isinstance(value.get("class_path"), str):  # the filter: built
                module, _, qualname = value["class_path"].rpartition(".")
                filter_cls = getattr(importlib.import_module(module), qualname)
                init_hints = get_type_hints(filter_cls.__init__)
                try:
                    filter_cls(**{arg: _build(init_hints[arg], v) if dataclasses.is_dataclass(init_hints.get(arg))
                                  and isinstance(v, dict) else v for arg, v in (value.get("init_args") or {}).items()})
                except ConfigError as exc:
                    raise ConfigError(f"bootstrap.{name}: {exc}") from None

    # -- what the loop needs of the trainer ---------------------------------------------------
    @staticmethod
    def max_epochs_for(iterations: int, epochs_per_iteration: int) -> int:
        """The trainer's ``max_epochs``: ``iterations x epochs_per_iteration`` (iteration 0,
        the flow iteration, trains no detector; with ``iterations=0`` one round still runs)."""
        return max(1, int(iterations)) * int(epochs_per_iteration)

    @staticmethod
    def reload_every(epochs_per_iteration: int) -> int:
        """The trainer's ``reload_dataloaders_every_n_epochs``: 1, so every epoch's crops are
        drawn afresh (epoch-seeded) from the labeled set of the latest iteration."""
        return 1

    def trainer_kwargs(self) -> dict[str, int]:
        """What ``L.Trainer(...)`` needs for this loop (``mbw fit`` links them from the config)."""
        return {"max_epochs": self.max_epochs_for(self.iterations, self.epochs_per_iteration),
                "reload_dataloaders_every_n_epochs": self.reload_every(self.epochs_per_iteration)}

    def _check_trainer(self, trainer: L.Trainer) -> None:
        want = self.trainer_kwargs()
        # Lightning's data connector sets this attribute in Trainer.__init__; Trainer does not declare it
        reload = trainer.reload_dataloaders_every_n_epochs  # type: ignore[attr-defined]
        have = {"max_epochs": trainer.max_epochs, "reload_dataloaders_every_n_epochs": reload}
        if have != want:
            raise ConfigError(f"the bootstrap loop needs Trainer({', '.join(f'{k}={v}' for k, v in want.items())}), "
                              f"got {have}: pass BootstrapCallback.trainer_kwargs() to the Trainer")

    # -- state in Lightning checkpoints ----------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        # the best detector weights of the iteration in progress travel too, so a run resumed
        # from a mid-iteration checkpoint restores the same weights at the iteration's end
        return {"completed": self.completed, "history": self.history, "best_val": self._best.key[0],
                "best_tie": self._best.key[1], "best_state": self._best.state}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.completed = int(state_dict.get("completed", -1))
        self.history = list(state_dict.get("history", []))
        self._best = BestWeights(worst=(float(state_dict.get("best_val", float("inf"))),
                                        float(state_dict.get("best_tie", float("inf")))))
        best = state_dict.get("best_state")
        self._best.state = dict(best) if isinstance(best, dict) else None

    # -- helpers -----------------------------------------------------------------------------
    @staticmethod
    def run_dir(trainer: L.Trainer) -> RunDir:
        return RunDir(trainer.default_root_dir)

    @staticmethod
    def datamodule(trainer: L.Trainer) -> MultiViewKeypointDataModule:
        dm = getattr(trainer, "datamodule", None)
        if not isinstance(dm, MultiViewKeypointDataModule):
            raise ConfigError(f"the bootstrap loop needs a MultiViewKeypointDataModule, got {type(dm).__name__}")
        return dm

    @staticmethod
    def _prior_logger(trainer: L.Trainer, k: int) -> ChildLogger | None:
        """The prior's training curve goes to the run's loggers as ``prior/iter_XX/...``."""
        return ChildLogger(trainer.loggers, f"prior/iter_{k:02d}") if trainer.loggers else None

    @staticmethod
    def nested_device(trainer: L.Trainer) -> dict[str, Any]:
        """``accelerator`` and ``devices`` for the nested Trainers (flow, prior): the outer trainer's
        device (on a GPU its index, so under DDP each rank trains its prior on its own GPU)."""
        dev = trainer.strategy.root_device
        return {"accelerator": dev.type, "devices": [dev.index] if dev.index is not None else 1}

    def _progress(self, trainer: L.Trainer) -> bool:
        return trainer.progress_bar_callback is not None

    def _log(self, trainer: L.Trainer, metrics: dict[str, Any], k: int) -> None:
        scalars = {f"bootstrap/{key}": float(val) for key, val in metrics.items()
                   if isinstance(val, int | float) and np.isfinite(val)}
        for logger in trainer.loggers:
            logger.log_metrics(scalars, step=k)

    # -- Lightning hooks -----------------------------------------------------------------------
    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        # Runs after the DataModule's setup and before the optimizers and dataloaders are made,
        # so the detector's first epoch already sees the labeled set of iteration 0.
        if stage != "fit":
            return
        self._check_trainer(trainer)
        dm = self.datamodule(trainer)
        self.check_inputs(dm)
        completed = self._completed_in_checkpoint(self.resume_from or trainer.ckpt_path)
        run = self.run_dir(trainer)
        if completed is None and run.iteration_labels(0).is_file() and self.resume:
            completed = 0  # killed before the first checkpoint: iteration 0 (flow, prior) is on disk
        if completed is not None and completed >= 0:
            self.completed = completed
            path = run.iteration_labels(completed)
            dm.set_labels(LabelSet.load(path))
            rank_zero_info(f"mbw: resuming after iteration {completed} ({path})")
            return
        self._iteration_zero(trainer, dm)

    def check_inputs(self, dm: MultiViewKeypointDataModule) -> None:
        """Enough manually labeled frames for the filter (:meth:`~mbw.filters.OutlierFilter.frames_needed`),
        or one line naming the labels."""
        dm.setup("fit")  # loads and validates frames and labels (idempotent)
        need = self.filter.frames_needed()
        assert dm.manual is not None  # set by dm.setup()
        have = int(dm.manual.any(1).sum())
        if have < need:
            raise InputError(dm.label_source(), f"{have} frames have manual labels, the shape prior needs at "
                             f"least {need}: label {need - have} more frame(s)")

    def _completed_in_checkpoint(self, ckpt_path: str | os.PathLike | None) -> int | None:
        """The last completed iteration saved in a Lightning checkpoint of this run."""
        if not ckpt_path:
            return None
        try:
            ckpt = load_checkpoint(Path(ckpt_path))
        except InputError:
            raise
        except Exception as exc:  # a corrupt or truncated checkpoint
            raise InputError(ckpt_path, f"cannot resume from this checkpoint ({type(exc).__name__})") from None
        for key, state in ckpt.get("callbacks", {}).items():
            if key.startswith(type(self).__qualname__) and isinstance(state, dict):
                return int(state.get("completed", -1))
        return None

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any,
                             batch_idx: int) -> None:
        # (the detector reseeds its augmentation from its own seed in its own hook)
        interrupts.check()

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # model selection: the iteration's weights with the best ``monitor`` on the held-out labels
        if trainer.sanity_checking:
            return
        metrics = trainer.callback_metrics
        if self.monitor not in metrics:
            raise ConfigError(f"bootstrap.monitor: the detector logs no '{self.monitor}' in validation "
                              f"(it logs {', '.join(sorted(k for k in metrics if k.startswith('val'))) or 'nothing'})")
        val = float(metrics[self.monitor])
        val = -val if self.monitor_mode == "max" else val  # kept as "lower is better"
        # a tie (PCK saturates on a small held-out set) goes to the lower validation loss
        tie = float(metrics["val/loss"]) if "val/loss" in metrics and self.monitor != "val/loss" else 0.0
        self._best.offer((val, tie), pl_module)

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # the detector's training time of an iteration: its first epoch's start (or, resumed, the
        # first epoch this process runs) to its last epoch's end, validation included
        if self._train_started is None or trainer.current_epoch % self.epochs_per_iteration == 0:
            self._train_started = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        interrupts.check()
        epoch = trainer.current_epoch + 1
        if epoch % self.epochs_per_iteration:
            return
        k = epoch // self.epochs_per_iteration
        if k <= self.completed:
            return
        self._best.restore(pl_module)
        self._best = BestWeights(worst=(float("inf"), float("inf")))
        if self.iterations > 0:
            self._detector_iteration(trainer, pl_module, self.datamodule(trainer), k)
        if k >= max(1, self.iterations):
            self._finish(trainer, pl_module, self.datamodule(trainer))

    # -- the iterations --------------------------------------------------------------------
    def _iteration_zero(self, trainer: L.Trainer, dm: MultiViewKeypointDataModule) -> None:
        t0 = time.perf_counter()
        run = self.run_dir(trainer)
        timings: dict[str, float] = {}
        manual_labels = dm.labels
        assert manual_labels is not None and dm.manual is not None and dm.W_manual is not None  # set by dm.setup()
        interrupts.check()
        device = self.nested_device(trainer)
        W_flow = propagate_labels(dm, self.flow_config, str(run.cache), self._progress(trainer), **device)
        timings["flow"] = time.perf_counter() - t0
        interrupts.check()
        t1 = time.perf_counter()
        W_flow, exchanged = correct_swaps(W_flow, dm.manual, dm.W_manual, dm.skeleton, self.swap_config)
        timings["swaps"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        W_train = np.where(dm.manual[..., None, None], dm.W_manual, W_flow)
        prior = fit_filter(self.filter, W_train, dm.manual, dm.ground_truth, self._prior_logger(trainer, 0), **device)
        timings["prior"] = time.perf_counter() - t1
        cand, _ = score_candidates(prior, W_flow, Source.FLOW, corrected=exchanged)
        labels = self._final(select_labels(manual_labels, [cand], self.select_config), 0)
        labels.box = self._boxes(dm, labels, W_flow, detections=False)
        self._complete(trainer, dm, 0, labels, prior, timings, time.perf_counter() - t0,
                       swaps=self._swap_metrics(exchanged, labels))

    def _detector_iteration(self, trainer: L.Trainer, pl_module: L.LightningModule, dm: MultiViewKeypointDataModule,
                            k: int) -> None:
        t0 = time.perf_counter()
        prev = dm.labels
        assert prev is not None and dm.manual is not None and dm.W_manual is not None  # set by dm.setup()
        timings: dict[str, float] = {}
        if self._train_started is not None:
            timings["detector_train"] = t0 - self._train_started
            self._train_started = None
        was_training = pl_module.training
        detector = cast(KeypointDetector, pl_module)  # the loop trains a KeypointDetector
        W_det, peak_det = predict_detector(detector, dm, prev.box, self.predict_batch_size, self._progress(trainer))
        pl_module.train(was_training)
        timings["detector_predict"] = time.perf_counter() - t0
        interrupts.check()
        t1 = time.perf_counter()
        W_raw = W_det
        W_det, exchanged = correct_swaps(W_det, dm.manual, dm.W_manual, dm.skeleton, self.swap_config)
        timings["swaps"] = time.perf_counter() - t1
        t1 = time.perf_counter()
        # The prior trusts (and calibrates its threshold on) the manual labels only: on the grown
        # labeled set, wrong pseudo-labels would raise the threshold iteration after iteration.
        # Detections everywhere else join its training as robust, down-weighted candidates.
        W_train = np.where(dm.manual[..., None, None], dm.W_manual, W_det)
        prior = fit_filter(self.filter, W_train, dm.manual, dm.ground_truth, self._prior_logger(trainer, k),
                           **self.nested_device(trainer))
        timings["prior"] = time.perf_counter() - t1
        cands = [score_candidates(prior, W_det, Source.DETECTOR, peak_det, exchanged)[0]]
        detections = {"W": W_det, "W_raw": W_raw, "exchanged": exchanged, "peak": peak_det,
                      "residual": cands[0].residual, "threshold": np.asarray(cands[0].threshold, np.float32)}
        labels = self._final(select_labels(prev, cands, self.select_config), k)
        labels.box = self._boxes(dm, labels, W_det, detections=True)
        self._complete(trainer, dm, k, labels, prior, timings, time.perf_counter() - t0, detections,
                       swaps=self._swap_metrics(exchanged, labels))

    def _final(self, labels: LabelSet, k: int) -> LabelSet:
        """The last iteration's labels (what users get) trust by likelihood
        (:func:`~mbw.bootstrap.select.final_trust`); the others as selected."""
        return final_trust(labels, self.select_config.trust_likelihood) if k >= self.iterations else labels

    def _boxes(self, dm: MultiViewKeypointDataModule, labels: LabelSet, candidates: np.ndarray,
               detections: bool) -> np.ndarray:
        """:func:`mbw.boxes.label_boxes` of ``labels`` and this iteration's ``candidates``."""
        seq = dm.sequence
        assert seq is not None  # set by dm.setup()
        sizes = [seq.image_size(v) for v in range(seq.num_views)]
        return label_boxes(labels.W, labels.accepted, candidates, sizes, self.box_config, detections)

    @staticmethod
    def _swap_metrics(exchanged: np.ndarray, labels: LabelSet) -> dict[str, float]:
        """How many candidate joints the swap correction exchanged, and how many of them the
        labeled set trusts (state CORRECTED)."""
        return {"swaps/exchanged_joints": float(exchanged.sum()),
                "swaps/corrected_joints": float((labels.joint_state == JointState.CORRECTED).sum())}

    def _complete(self, trainer: L.Trainer, dm: MultiViewKeypointDataModule, k: int, labels: LabelSet,
                  prior: OutlierFilter, timings: dict[str, float], seconds: float,
                  candidates: dict[str, np.ndarray] | None = None, swaps: dict[str, float] | None = None) -> None:
        interrupts.check()
        labels, code = lift(prior, labels)
        if trainer.world_size > 1:  # every rank computed the iteration; all go on with rank 0's labels
            labels = trainer.strategy.broadcast(labels, src=0)
        metrics = outputs.iteration_metrics(labels, dm.ground_truth, prior, reference_bone(dm.skeleton))
        metrics.update(swaps or {})
        metrics.update({f"time/{key}": val for key, val in timings.items()})
        metrics["time/iteration"] = seconds
        assert dm.sequence is not None  # set by dm.setup()
        labels.meta.update({"iteration": k, "view_names": list(dm.sequence.view_names),
                            "threshold": float(prior.threshold)})
        if trainer.is_global_zero:
            outputs.save_iteration(self.run_dir(trainer), k, labels, metrics, candidates)
        outputs.log_iteration(trainer, dm, labels, code, metrics, k)
        self._log(trainer, metrics, k)
        dm.set_labels(labels)
        self.completed = k
        self.history.append({"iteration": k, **{m: v for m, v in metrics.items() if isinstance(v, int | float)}})
        rank_zero_info(outputs.summary_line(k, metrics))

    def _finish(self, trainer: L.Trainer, pl_module: L.LightningModule, dm: MultiViewKeypointDataModule) -> None:
        run = self.run_dir(trainer)
        labels = dm.labels
        assert labels is not None  # set by dm.setup(), replaced by every iteration
        labels = in_bone_units(labels, dm.skeleton)  # the 3D users get: median bone length 1
        interrupts.check()
        if trainer.is_global_zero:
            outputs.write_final(run, dm, labels)
        outputs.save_checkpoint(trainer, run.detector)  # every rank: a collective under DDP
        if not trainer.is_global_zero:
            return
        if self.report:
            outputs.write_report(run, dm, labels, self.history, self.report_video_frames)
        rank_zero_info(outputs.summary_table(self.history))
        rank_zero_info(f"mbw: results in {run.labels}; next frames to label in {run.frames_to_label}")

    # make deepcopy (used by Lightning for some strategies) cheap and safe
    def __deepcopy__(self, memo):
        new = copy.copy(self)
        new._best = BestWeights(worst=(float("inf"), float("inf")))
        return new
