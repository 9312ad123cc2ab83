"""The shape prior as an outlier filter (:class:`ShapePriorFilter`): fit, predict, score.

:class:`ShapePriorFilter` wraps :class:`~mbw.models.nrsfm.NRSfMPrior` behind the
:class:`~mbw.filters.OutlierFilter` interface.

Training data (:mod:`mbw.prior.data`): the trusted samples (Huber loss; the frames are split into
train and held-out validation frames, ``val_fraction``), plus, when ``candidate_weight > 0``,
every candidate sample of the non-validation frames, self-supervised with the robust
(Geman-McClure) loss whose scale is annealed, weighted by ``candidate_weight``; ``trusted_share``
of each batch comes from the trusted frames. With 1-2% trusted frames the candidates are what
teaches the shape space; the saturating loss keeps gross outliers from pulling the prior. Early
stopping watches the held-out trusted frames' reprojection error, and the best weights are
restored (:mod:`mbw.prior.training`).

Score of a sample (:class:`~mbw.prior.config.PriorScoringConfig`): its joints' reprojection
residuals (fractions of the box diagonal of the reprojection) are standardized per view and joint
(``standardize=True``: divided by the median residual of that joint in that view over the samples
given to ``fit``, times the mean of those medians, so the unit stays box-diagonal fractions; this
removes the prior's systematic errors, e.g. weak perspective on wide-angle lenses), then reduced
over the joints (``reduce``, default the worst joint). The accept threshold follows
``PriorConfig.threshold`` (:mod:`mbw.prior.config`).
"""

from __future__ import annotations

import copy
import os
import time
from dataclasses import replace
from typing import Any, get_args

import numpy as np
import torch

from mbw.errors import ConfigError
from mbw.filters import FilterResult, FitContext, OutlierFilter, calibrate_threshold, joint_scales, make_result
from mbw.models.nrsfm import NRSfMPrior
from mbw.prior.config import Accelerator, PriorConfig, is_accelerator, min_trusted_frames_needed
from mbw.prior.data import split_frames, training_loaders
from mbw.prior.parallel import map_forked, spare_workers
from mbw.prior.persistence import load_prior, save_prior
from mbw.prior.training import PriorTraining, torch_threads, training_device

__all__ = ["MIN_SAMPLE_JOINTS", "ShapePriorFilter"]


#: the fewest joints a sample needs to be trained on (a weak-perspective camera needs three)
MIN_SAMPLE_JOINTS = 3


def _validate(W: np.ndarray, trusted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    W = np.asarray(W, np.float32)
    if W.ndim != 4 or W.shape[-1] != 2:
        raise ValueError(f"W must be (N, V, P, 2), got {W.shape}")
    trusted = np.asarray(trusted, bool)
    if trusted.shape != W.shape[:2]:
        raise ValueError(f"trusted must be (N, V) = {W.shape[:2]}, got {trusted.shape}")
    return W, trusted


_DEFAULT = PriorConfig()


class ShapePriorFilter(OutlierFilter):
    """The multi-view NRSfM prior as an :class:`~mbw.filters.OutlierFilter`.

    Args:
        config: the prior's settings (the loop's ``bootstrap.filter.init_args.config``).

    Attributes after :meth:`fit`: ``module`` (the trained :class:`NRSfMPrior`), ``threshold``,
    ``history`` (list of ``{"epoch", "step", "train_loss", "val_error"}``), ``train_seconds``
    (all restarts), ``val_scores`` (held-out trusted scores used for calibration),
    ``restart_errors`` (each restart's best validation error; with ``training.restart_steps``, the
    dropped restarts' best when they stopped), ``restart_histories`` (each restart's validation
    history), ``restart_steps_done`` (each restart's optimiser steps) and ``restart`` (the one kept).
    ``logger`` (None: none) takes the first restart's training curve; :meth:`for_run` sets it and
    the device from the run.
    """

    def __init__(self, config: PriorConfig = _DEFAULT) -> None:
        self.config = copy.deepcopy(config)
        self.logger: Any = None
        self.module: NRSfMPrior | None = None
        self.threshold: float = float(self.config.threshold.floor)
        self.history: list[dict[str, float]] = []
        self.train_seconds: float = 0.0
        self.val_scores: np.ndarray = np.zeros(0, np.float32)
        self.num_views: int | None = None
        self.joint_scale: np.ndarray | None = None  # (V, P) typical residual per view and joint
        self.val_error: float = float("inf")  # the best validation error of the training kept
        self.restart_errors: list[float] = []
        self.restart_histories: list[list[dict[str, float]]] = []
        self.restart_steps_done: list[int] = []
        self.restart: int = 0
        self._training: PriorTraining | None = None  # a training under way (inside fit)
        self._data: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def for_run(self, context: FitContext) -> ShapePriorFilter:
        """An unfitted prior with this one's settings, on ``context``'s device (when it names one)
        and with its training curve to ``context.logger``."""
        config = self.config
        if context.accelerator is not None:
            if not is_accelerator(context.accelerator):
                raise ConfigError(f"the shape prior trains on {', '.join(get_args(Accelerator))}, not on "
                                  f"{context.accelerator!r}")
            config = replace(config, runtime=replace(config.runtime, accelerator=context.accelerator,
                                                     devices=context.devices))
        out = ShapePriorFilter(config)
        out.logger = context.logger
        return out

    def frames_needed(self) -> int:
        return min_trusted_frames_needed(self.config)

    # ------------------------------------------------------------------ training
    def fit(self, W: np.ndarray, trusted: np.ndarray) -> ShapePriorFilter:
        """Train on ``W`` (N, V, P, 2) with ``trusted`` (N, V) samples, ``training.restarts`` times
        (the first restart's logger only); keep the lowest validation error; calibrate the threshold.

        With ``training.restart_steps`` below ``max_steps``, every restart trains to its first
        validation at or after that step and only the lowest validation error so far trains on;
        the others' ``restart_errors`` are their best at that point."""
        cfg, rt = self.config.training, self.config.runtime
        n = max(1, cfg.restarts)
        if n == 1:
            return self.fit_one(W, trusted)
        early = cfg.restart_steps is not None and cfg.restart_steps < cfg.max_steps
        workers = 0
        if not early and rt.parallel_restarts and rt.accelerator == "cpu":
            workers = min(n - 1, spare_workers(rt.num_threads))
        until = cfg.restart_steps if early else None
        with torch_threads(rt.num_threads if rt.accelerator == "cpu" else None):
            if workers:  # restarts 1.. in forked processes while this one trains restart 0
                run0, done = map_forked(_train_restart, [(self.config, W, trusted, r) for r in range(1, n)],
                                        workers, rt.num_threads, lambda: self._start(W, trusted, 0))
            else:
                run0, done = self._start(W, trusted, 0, until=until), [None] * (n - 1)
            fits: list[ShapePriorFilter] = [self]
            runs: list[Any] = [run0]
            for r, state in enumerate(done, 1):  # state None: not trained in a child, so here
                f = ShapePriorFilter(self.config)
                runs.append(f._start(W, trusted, r, until=until) if state is None else f._trained(state, W.shape[2]))
                fits.append(f)
            errors = [t.best_error for t in runs]
            best = fits[int(np.argmin(errors))]
            if best._training is None:  # trained in a child process: its best weights are in place
                best._data = self._data
                best._calibrate()
            else:
                best._finish()
        errors[best.restart] = best.val_error
        seconds = float(sum(f.train_seconds for f in fits))
        histories, steps = [t.history for t in runs], [t.step for t in runs]
        for f in fits:
            f._training = f._data = None
        if best is not self:
            logger = self.logger
            self.__dict__.update(best.__dict__)
            self.logger = logger
        self.train_seconds = seconds
        self.restart_errors, self.restart_histories, self.restart_steps_done = errors, histories, steps
        self.fit_summary = {} if len(errors) < 2 else {
            "restart": float(self.restart), **{f"restart{r}/val_error": float(e) for r, e in enumerate(errors)}}
        return self

    def fit_one(self, W: np.ndarray, trusted: np.ndarray, restart: int = 0) -> ShapePriorFilter:
        """One training, no restarts: the ``restart``-th of :meth:`fit` (initialisation and batches
        seeded by ``seed + 7919 * restart``, the held-out frames by ``seed``, as in every restart);
        calibrate the threshold."""
        with torch_threads(self.config.runtime.num_threads if self.config.runtime.accelerator == "cpu" else None):
            training = self._start(W, trusted, restart)
            self._finish()
        self.restart_errors = [self.val_error]
        self.restart_histories, self.restart_steps_done = [training.history], [training.step]
        self._training = self._data = None
        self.fit_summary = {}
        return self

    def _start(self, W: np.ndarray, trusted: np.ndarray, restart: int, until: int | None = None) -> PriorTraining:
        """Set up the ``restart``-th training and train it to the end (``until``: to the first
        validation at or after that step); the training, also kept for :meth:`_finish`."""
        W, trusted = _validate(W, trusted)
        # a sample with fewer than MIN_SAMPLE_JOINTS joints fixes no camera; in training, its
        # normalised 2D blows up (one two-joint flow track took the human demo's 3D from 39 mm to 230 mm)
        few = np.isfinite(W).all(-1).sum(-1) < MIN_SAMPLE_JOINTS  # (N, V)
        W = np.where(few[..., None, None], np.nan, W).astype(np.float32)
        cfg, rt = self.config.training, self.config.runtime
        # the held-out frames come from the config's seed, the same for every restart
        seed = self.config.seed + 7919 * restart
        self.restart = restart
        V, P = W.shape[1:3]
        train_f, val_f = split_frames(trusted, cfg, self.config.seed)
        t0 = time.perf_counter()
        train_dl, val_dl = training_loaders(W, trusted, train_f, val_f, cfg, seed)
        torch.manual_seed(seed)
        module = self.module = NRSfMPrior(P, self.config.model, self.config.training)
        self.num_views = V
        self._data = (W, trusted, val_f)
        training = self._training = PriorTraining(module, train_dl, val_dl, cfg,
                                                  training_device(rt.accelerator, rt.devices), self.logger,
                                                  rt.progress_bar).run(until)
        self.train_seconds = time.perf_counter() - t0
        return training

    def _finish(self) -> ShapePriorFilter:
        """Train the started training on to its end, restore its best weights and calibrate."""
        training = self._training
        assert training is not None
        t0 = time.perf_counter()
        self.history = training.run().finish()
        self.train_seconds += time.perf_counter() - t0
        self.module = training.module.cpu().eval()
        return self._calibrate()

    def _trained(self, state: dict[str, Any], num_joints: int) -> _TrainedElsewhere:
        """Take a restart trained in another process (:func:`_train_restart`'s ``state``): its best
        weights, history and time; what :meth:`fit` reads of a training, as that training."""
        self.restart, self.num_views = int(state["restart"]), int(state["num_views"])
        self.module = NRSfMPrior(num_joints, self.config.model, self.config.training)
        self.module.load_state_dict({k: torch.from_numpy(v) for k, v in state["weights"].items()})
        self.module.eval()
        self.history, self.train_seconds = state["history"], float(state["train_seconds"])
        return _TrainedElsewhere(self.history, int(state["step"]))

    def _calibrate(self) -> ShapePriorFilter:
        """The trained module's validation error, the joints' typical residuals and the threshold."""
        assert self._data is not None and self.module is not None
        self.val_error = _best_error(self.history)  # the weights restored
        W, trusted, val_f = self._data
        fit_res = self.score(W, calibrated=False)
        self.joint_scale = joint_scales(fit_res.residual)
        Wt = np.where(trusted[:, :, None, None], W, np.nan)
        val = self.score(Wt[val_f], calibrated=False)
        self.val_scores = val.score[trusted[val_f]]
        self.threshold = calibrate_threshold(self.val_scores, self.config.threshold)
        return self

    # ------------------------------------------------------------------ scoring
    def predict(self, W: np.ndarray) -> dict[str, np.ndarray]:
        """Raw outputs for ``W`` (N, V, P, 2): ``S`` (N, P, 3), ``code`` (N, K), ``W_hat``
        (N, V, P, 2) (the reprojection), ``R`` (N, V, 2, 3), ``s`` (N, V), ``t`` (N, V, 2),
        ``view_weight`` (N, V). Views without any joint are NaN in ``W_hat``, ``R``, ``s``,
        ``t``; frames without any view are NaN in ``S`` and ``code``."""
        if self.module is None:
            raise RuntimeError("call fit() or load() before score()")
        with torch_threads(self.config.runtime.num_threads):
            return self._predict(np.asarray(W, np.float32))

    def _predict(self, W: np.ndarray) -> dict[str, np.ndarray]:
        assert self.module is not None
        keys = ("S", "code", "W_hat", "R", "s", "t", "view_weight")
        parts: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        self.module.eval()
        for i in range(0, W.shape[0], self.config.runtime.score_batch):
            res = self.module.infer(torch.as_tensor(W[i : i + self.config.runtime.score_batch]))
            for k in keys:
                parts[k].append(getattr(res, k).detach().cpu().numpy())
        out: dict[str, np.ndarray] = {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}
        view_ok = np.isfinite(W).all(-1).any(-1)  # (N, V): a view without joints has no camera
        frame_ok = view_ok.any(1)
        for k in ("W_hat", "R", "s", "t"):
            out[k][~view_ok] = np.nan
        for k in ("S", "code"):
            out[k][~frame_ok] = np.nan
        return out

    def score(self, W: np.ndarray, calibrated: bool = True) -> FilterResult:
        """Score every sample of ``W`` (N, V, P, 2) (see :class:`~mbw.filters.FilterResult`).

        The score of a sample is the worst joint's residual after :func:`~mbw.filters.standardize`
        with :attr:`joint_scale` (the typical residual per view and joint on the fit samples),
        in box-diagonal units. ``W_hat`` is the reprojection, or with ``denoise_factor`` set the
        candidates with only their poorly fitted (and missing) joints replaced by it.
        """
        W = np.asarray(W, np.float32)
        out = self.predict(W)
        thr = self.threshold if calibrated else float("inf")
        cfg = self.config.scoring
        res = make_result(
            W,
            out["W_hat"],
            thr,
            cfg.reduce,
            cfg.min_joint_fraction,
            S=out["S"],
            code=out["code"],
            joint_scale=self.joint_scale if cfg.standardize else None,
            denoise_factor=cfg.denoise_factor if calibrated else None,
        )
        res.W_reproj = out["W_hat"].astype(np.float32)
        res.cameras = {"R": out["R"], "s": out["s"], "t": out["t"]}
        return res

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> None:
        """Write weights, config and threshold to ``path`` (:func:`~mbw.prior.persistence.save_prior`)."""
        save_prior(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ShapePriorFilter:
        """Read a filter written by :meth:`save` (:func:`~mbw.prior.persistence.load_prior`)."""
        return load_prior(path, cls)


class _TrainedElsewhere:
    """What :meth:`ShapePriorFilter.fit` reads of a restart trained in a child process: its
    validation history, steps and best validation error (as :class:`PriorTraining` has them)."""

    def __init__(self, history: list[dict[str, float]], step: int) -> None:
        self.history, self.step, self.best_error = history, step, _best_error(history)


def _best_error(history: list[dict[str, float]]) -> float:
    """The lowest finite validation error of a training's history (inf without one): the one
    whose weights :class:`~mbw.best_weights.BestWeights` kept."""
    errors = [h["val_error"] for h in history if np.isfinite(h["val_error"])]
    return min(errors) if errors else float("inf")


def _train_restart(config: PriorConfig, W: np.ndarray, trusted: np.ndarray, restart: int) -> dict[str, Any]:
    """The ``restart``-th training of :meth:`ShapePriorFilter.fit` to its end, its best weights
    restored (run in a child process by :func:`mbw.prior.parallel.map_forked`; no progress bar,
    no logger): what :meth:`ShapePriorFilter._trained` takes back."""
    config = replace(config, runtime=replace(config.runtime, progress_bar=False))
    f = ShapePriorFilter(config)
    training = f._start(W, trusted, restart)
    history = training.finish()
    weights = {k: v.detach().cpu().numpy().copy() for k, v in training.module.state_dict().items()}
    return {"restart": restart, "num_views": f.num_views, "weights": weights, "history": history,
            "step": training.step, "train_seconds": f.train_seconds}
