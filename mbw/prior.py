"""Functional API of the shape prior for the bootstrap loop and ``mbw lift``.

:class:`ShapePriorFilter` wraps :class:`~mbw.models.nrsfm.NRSfMPrior` and an inner
``lightning.Trainer`` behind the :class:`~mbw.filters.OutlierFilter` interface::

    flt = ShapePriorFilter(PriorConfig(seed=0)).fit(W, trusted)   # W (N, V, P, 2), trusted (N, V)
    res = flt.score(W)                                            # FilterResult

Training data (settings in :class:`PriorTrainingConfig`): the trusted samples (Huber loss; the
frames are split into train and held-out validation frames, ``val_fraction``), plus, when
``candidate_weight > 0``, every candidate sample of the non-validation frames, self-supervised
with the robust (Geman-McClure) loss whose scale is annealed, weighted by ``candidate_weight``;
``trusted_share`` of each batch comes from the trusted frames. With 1-2% trusted frames the
candidates are what teaches the shape space; the saturating loss keeps gross outliers from
pulling the prior. Early stopping watches the held-out trusted frames' reprojection error, and
the best weights are restored.

Score of a sample (:class:`PriorScoringConfig`): its joints' reprojection residuals (fractions of
the box diagonal of the reprojection) are standardized per view and joint (``standardize=True``:
divided by the median residual of that joint in that view over the samples given to ``fit``,
times the mean of those medians, so the unit stays box-diagonal fractions; this removes the
prior's systematic errors, e.g. weak perspective on wide-angle lenses), then reduced over the
joints (``reduce``, default the worst joint).

Accept threshold (``PriorConfig.threshold``, a :class:`~mbw.filters.ThresholdRule`): by default
``max(floor, factor * quantile(held-out trusted scores, q))`` = ``max(0.03, q95)`` of the scores
of the held-out trusted frames, which the prior never trained on; ``mode='mad'`` uses
``median + k * 1.4826 * MAD``; ``mode='fixed'`` with ``value`` sets an absolute threshold.
Nothing is min-max normalised, so a threshold means the same on every run.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import numpy as np
import torch
from torch.utils.data import BatchSampler, DataLoader, Dataset, WeightedRandomSampler

from mbw.best_weights import BestWeights
from mbw.errors import ConfigError, InputError
from mbw.filters import (
    FilterResult,
    FitContext,
    OutlierFilter,
    ThresholdRule,
    calibrate_threshold,
    check_reduce,
    joint_scales,
    make_result,
)
from mbw.io.atomic import atomic_path
from mbw.models.nrsfm import NRSfMPrior

__all__ = [
    "PriorConfig", "PriorModelConfig", "PriorRuntimeConfig", "PriorScoringConfig", "PriorTrainingConfig",
    "ShapePriorFilter", "min_trusted_frames_needed",
]


#: robust losses of :class:`~mbw.models.nrsfm.NRSfMPrior`
RobustLoss = Literal["gm", "huber", "l2"]
#: Lightning accelerators the prior's inner Trainer takes
Accelerator = Literal["cpu", "gpu", "cuda", "mps", "auto"]


@dataclass
class PriorModelConfig:
    """The network of :class:`~mbw.models.nrsfm.NRSfMPrior`.

    Attributes:
        dims: encoder/decoder dictionary sizes before the bottleneck.
        bottleneck: size of the pooled shape code.
        code_head: 'factor' (rank-one factorisation of the bottleneck blocks) or 'gram' (MLP on
            their Gram matrix); see :class:`~mbw.models.nrsfm.NRSfMPrior`.
        onp_iters: IRLS rounds of the weak-perspective camera solve.
        view_iters: robust view re-weighting rounds at inference.

    Test-time refinement, a linear (rank-3K) decoder, its low-rank initialisation and shape
    normalisation were measured and rejected (docs/benchmarks.md, "Candidates"), and removed.
    """

    dims: tuple[int, ...] = (256, 128, 64)
    bottleneck: int = 16
    code_head: Literal["factor", "gram"] = "gram"
    onp_iters: int = 2
    view_iters: int = 2


@dataclass
class PriorTrainingConfig:
    """How the prior is trained on the labels (and, robustly, on the candidates).

    Attributes:
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        max_steps: hard cap on optimiser steps (also the length of the learning-rate decay).
        max_epochs: cap on epochs (an epoch is ``steps_per_epoch`` batches).
        steps_per_epoch: batches between validations.
        batch_size: frames per batch.
        patience: validations without improvement before early stopping.
        val_fraction: share of trusted frames held out for early stopping and calibration.
        min_trusted_frames: fewest trusted frames accepted by :meth:`ShapePriorFilter.fit`.
        candidate_weight: loss weight of self-supervised candidate samples (0: trusted only).
        trusted_share: share of each batch drawn from trusted frames when candidates are used.
        loss: robust loss of candidate samples, 'gm' (Geman-McClure), 'huber' or 'l2'.
        trusted_loss: loss of trusted samples.
        anneal_steps: steps over which the candidates' robust scale falls from 5x to 1x.
        loss_scale: robust loss scale in normalised units (RMS joint radius = 1).
        joint_dropout: training dropout of single joints from the encoder input.
        view_dropout: training dropout of whole views from the code pooling.
        noise: training jitter of the encoder input (normalised units).
        restarts: trainings from different initialisations, on the same held-out frames; the one
            with the lowest validation error is kept. One training in a few ends in a poor local
            minimum, with several times the others' validation error, a calibrated threshold that
            accepts wrong joints and a 3D two to three times worse (docs/benchmarks.md, "Restarts").

    Distillation from a low-rank NRSfM was measured and rejected (docs/benchmarks.md,
    "Candidates"), and removed.
    """

    lr: float = 2e-3
    weight_decay: float = 1e-4
    max_steps: int = 4000
    max_epochs: int = 1000
    steps_per_epoch: int = 25
    batch_size: int = 64
    patience: int = 80
    val_fraction: float = 0.25
    min_trusted_frames: int = 3
    candidate_weight: float = 1.0
    trusted_share: float = 0.2
    loss: RobustLoss = "gm"
    trusted_loss: RobustLoss = "huber"
    anneal_steps: int = 600
    loss_scale: float = 0.1
    joint_dropout: float = 0.1
    view_dropout: float = 0.3
    noise: float = 0.005
    restarts: int = 2


@dataclass
class PriorScoringConfig:
    """How a sample's score, acceptance and denoised joints come from its reprojection.

    Attributes:
        reduce: per-sample score from per-joint residuals: 'max', 'mean' or 'qXX'. The
            reprojection scored is the frame's one 3D shape seen by each of its views.
        standardize: divide each joint's residual by its typical value per view and joint
            (median over the samples given to ``fit``) before the score, rescaled to
            box-diagonal units: removes the prior's systematic errors (weak perspective).
        denoise_factor: ``W_hat`` keeps the candidate joints whose standardized residual is at
            most this times the threshold and replaces the others by the reprojection
            (None: every joint is replaced by the reprojection).
        min_joint_fraction: a sample is accepted only if at least this share of joints is present.
    """

    reduce: str = "max"
    standardize: bool = True
    denoise_factor: float | None = 1.0
    min_joint_fraction: float = 0.5

    def __post_init__(self) -> None:
        check_reduce(self.reduce)


@dataclass
class PriorRuntimeConfig:
    """Where and how the prior runs (no effect on results on a CPU).

    Attributes:
        accelerator: Lightning accelerator ('cpu', 'gpu', 'auto'); the bootstrap loop passes
            the outer trainer's.
        devices: Lightning devices of the training (a count, or device indices); the bootstrap
            loop passes the outer trainer's device (under DDP, each rank's own).
        progress_bar: show Lightning's progress bar.
        score_batch: frames per inference batch.
        num_threads: torch intra-op threads while training and scoring on a CPU (None: torch's
            default). The network is tiny, so one thread is fastest; more threads only contend.
    """

    accelerator: Accelerator = "cpu"
    devices: int | list[int] = 1
    progress_bar: bool = False
    score_batch: int = 2048
    num_threads: int | None = 1


@dataclass
class PriorConfig:
    """Settings of the shape prior, in parts (all typed, usable as a LightningCLI argument:
    ``--bootstrap.filter.config.training.max_steps 300``).

    Attributes:
        seed: seed of initialisation, splits and sampling.
        model: the network (:class:`PriorModelConfig`).
        training: training (:class:`PriorTrainingConfig`).
        scoring: scores, acceptance and denoising (:class:`PriorScoringConfig`).
        threshold: how the accept threshold is calibrated (:class:`~mbw.filters.ThresholdRule`).
        runtime: accelerator, threads, batch sizes (:class:`PriorRuntimeConfig`).
    """

    seed: int = 0
    model: PriorModelConfig = field(default_factory=PriorModelConfig)
    training: PriorTrainingConfig = field(default_factory=PriorTrainingConfig)
    scoring: PriorScoringConfig = field(default_factory=PriorScoringConfig)
    threshold: ThresholdRule = field(default_factory=ThresholdRule)
    runtime: PriorRuntimeConfig = field(default_factory=PriorRuntimeConfig)

    def module_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`~mbw.models.nrsfm.NRSfMPrior` (besides ``num_joints``)."""
        m, t = self.model, self.training
        return dict(
            dims=tuple(m.dims), bottleneck=m.bottleneck, code_head=m.code_head, onp_iters=m.onp_iters,
            view_iters=m.view_iters, lr=t.lr, weight_decay=t.weight_decay,
            loss=t.loss, loss_scale=t.loss_scale, joint_dropout=t.joint_dropout, view_dropout=t.view_dropout,
            noise=t.noise, trusted_loss=t.trusted_loss, anneal_steps=t.anneal_steps, lr_decay_steps=t.max_steps,
        )

    def with_overrides(self, assignments: list[str]) -> PriorConfig:
        """A copy with ``PART.FIELD=VALUE`` overrides applied (``training.max_steps=4000``,
        ``model.dims=256,128,64``, ``seed=3``), each value parsed by the field's type.
        Unknown parts or fields, and values that do not parse, raise ValueError."""
        cfg = copy.deepcopy(self)
        for a in assignments:
            key, eq, text = a.partition("=")
            if not eq:
                raise ValueError(f"prior setting {a!r}: expected PART.FIELD=VALUE")
            *parts, leaf = key.strip().split(".")
            obj: Any = cfg
            for part in parts:
                if not dataclasses.is_dataclass(obj) or part not in {f.name for f in dataclasses.fields(obj)}:
                    raise ValueError(f"prior setting {a!r}: unknown part {part!r}")
                obj = getattr(obj, part)
            if not dataclasses.is_dataclass(obj) or leaf not in {f.name for f in dataclasses.fields(obj)}:
                raise ValueError(f"prior setting {a!r}: unknown field {leaf!r}")
            old = getattr(obj, leaf)
            text = text.strip()
            try:
                if dataclasses.is_dataclass(old):
                    raise ValueError("is a part, not a field")
                if isinstance(old, tuple):
                    value: Any = tuple(int(x) for x in text.split(","))
                elif isinstance(old, bool):
                    if text.lower() not in ("true", "false", "1", "0"):
                        raise ValueError("expected true or false")
                    value = text.lower() in ("true", "1")
                elif old is None or text.lower() == "none":
                    value = None if text.lower() == "none" else float(text)
                else:
                    value = type(old)(text)
            except ValueError as exc:
                raise ValueError(f"prior setting {a!r}: {exc}") from None
            choices = _choices(get_type_hints(type(obj)).get(leaf))
            if choices and value not in choices:
                raise ValueError(f"prior setting {a!r}: choose one of {', '.join(map(str, choices))}")
            setattr(obj, leaf, value)
        try:
            return PriorConfig.from_dict(cfg.to_dict())  # every part's own checks
        except ConfigError as exc:
            raise ValueError(str(exc)) from None

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (for saving; :meth:`from_dict` inverts it)."""
        d = dataclasses.asdict(self)
        d["model"]["dims"] = list(d["model"]["dims"])
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PriorConfig:
        parts = {"model": PriorModelConfig, "training": PriorTrainingConfig, "scoring": PriorScoringConfig,
                 "threshold": ThresholdRule, "runtime": PriorRuntimeConfig}
        unknown = set(d) - set(parts) - {"seed"}
        if unknown:
            raise ValueError(f"unknown prior settings {sorted(unknown)}")
        kw: dict[str, Any] = {name: part(**d.get(name, {})) for name, part in parts.items()}
        kw["model"].dims = tuple(kw["model"].dims)
        return cls(seed=int(d.get("seed", 0)), **kw)


def _choices(hint: Any) -> tuple[Any, ...]:
    """The values a ``Literal`` type hint (or an optional one) allows; () for any other hint."""
    if get_origin(hint) is Literal:
        return get_args(hint)
    choices = tuple(c for arg in get_args(hint) if get_origin(arg) is Literal for c in get_args(arg))
    return choices + (None,) if choices and type(None) in get_args(hint) else choices


def min_trusted_frames_needed(config: PriorConfig | None = None) -> int:
    """Fewest trusted frames :meth:`ShapePriorFilter.fit` accepts."""
    return (config or PriorConfig()).training.min_trusted_frames


class _FrameSet(Dataset):
    """Frames of 2D candidates with a per-sample loss weight and trusted flag; indexed by a
    list of frame indices it returns a whole batch (no per-item collation)."""

    def __init__(self, W: np.ndarray, weight: np.ndarray, trusted: np.ndarray) -> None:
        self.W = torch.as_tensor(W, dtype=torch.float32)  # (M, V, P, 2)
        self.weight = torch.as_tensor(weight, dtype=torch.float32)  # (M, V)
        self.trusted = torch.as_tensor(trusted, dtype=torch.bool)  # (M, V)

    def __len__(self) -> int:
        return self.W.shape[0]

    def __getitem__(self, idx: list[int]) -> dict[str, torch.Tensor]:
        i = torch.as_tensor(idx, dtype=torch.long)
        return {"W": self.W[i], "weight": self.weight[i], "trusted": self.trusted[i]}


@contextlib.contextmanager
def _threads(n: int | None) -> Iterator[None]:
    """Run with ``n`` intra-op torch threads (None: leave as is), restoring the old value."""
    if n is None:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(old)


def training_device(accelerator: str, devices: int | list[int]) -> torch.device:
    """The one torch device the prior trains on for a Lightning-style ``accelerator`` and
    ``devices`` (a count: the first device of that kind; a list of indices: its first, which is
    each DDP rank's own device as the bootstrap loop passes it)."""
    index = (devices[0] if devices else 0) if isinstance(devices, list) else 0
    if accelerator == "auto":
        accelerator = "cuda" if torch.cuda.is_available() else "mps" if torch.backends.mps.is_available() else "cpu"
    if accelerator == "cpu":
        return torch.device("cpu")
    if accelerator == "mps":
        return torch.device("mps")
    return torch.device("cuda", int(index))


def train_prior(module: NRSfMPrior, train_dl: DataLoader, val_dl: DataLoader, cfg: PriorTrainingConfig,
                device: torch.device, logger: Any = None) -> list[dict[str, float]]:
    """Train ``module`` in a plain loop (the module's own ``training_step``, ``validation_step``
    and ``configure_optimizers``); returns the history, one ``{"epoch", "step", "train_loss",
    "val_error"}`` per validation.

    An epoch is one pass over ``train_dl`` (``steps_per_epoch`` batches); a validation on
    ``val_dl`` follows each complete epoch. Training stops after ``max_steps`` optimiser steps,
    ``max_epochs`` epochs, ``patience`` validations without a lower ``val_error``, or a
    non-finite one; the weights of the lowest ``val_error`` are restored at the end
    (:class:`~mbw.best_weights.BestWeights`). ``logger`` (a Lightning logger, or None) receives
    ``train_loss`` every ``steps_per_epoch`` steps and ``val_error`` after each validation.
    """
    module.to(device)
    optim = module.configure_optimizers()
    opt, sched = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    best, history, step, wait = BestWeights(), [], 0, 0

    def on_device(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: v.to(device) for k, v in batch.items()}

    for epoch in range(cfg.max_epochs):
        module.train()
        losses: list[float] = []
        done = n_batches = 0
        for n_batches, batch in enumerate(train_dl, 1):
            module.steps_done = step
            opt.zero_grad(set_to_none=True)
            loss = module.training_step(on_device(batch), n_batches - 1)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            losses.append(float(loss.detach()))
            if logger is not None and step % cfg.steps_per_epoch == 0:
                logger.log_metrics({"train_loss": losses[-1]}, step=step)
            if step >= cfg.max_steps:
                done = 1
                break
        if n_batches < len(train_dl):  # max_steps inside the epoch: no validation
            break
        module.eval()
        with torch.no_grad():
            errs = [float(module.validation_step(on_device(b), i)) for i, b in enumerate(val_dl)]
        val = float(np.mean(errs)) if errs else float("nan")
        if logger is not None:
            logger.log_metrics({"val_error": val}, step=step)
        history.append({"epoch": epoch, "step": step, "train_loss": sum(losses) / len(losses) if losses
                        else float("nan"), "val_error": val})
        if best.offer(val, module):
            wait = 0
        else:
            wait += 1
        if done or wait >= cfg.patience or not np.isfinite(val):
            break
    best.restore(module)
    module.eval()
    return history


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
    ``restart_errors`` (each restart's best validation error) and ``restart`` (the one kept).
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
        self.restart: int = 0

    def for_run(self, context: FitContext) -> ShapePriorFilter:
        """An unfitted prior with this one's settings, on ``context``'s device (when it names one)
        and with its training curve to ``context.logger``."""
        config = self.config
        if context.accelerator is not None:
            config = replace(config, runtime=replace(config.runtime, accelerator=context.accelerator,
                                                     devices=context.devices))
        out = ShapePriorFilter(config)
        out.logger = context.logger
        return out

    def frames_needed(self) -> int:
        return min_trusted_frames_needed(self.config)

    # ------------------------------------------------------------------ training
    def _split(self, trusted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config.training
        frames = np.flatnonzero(trusted.any(1))
        if frames.size < cfg.min_trusted_frames:
            raise InputError(
                None,
                f"the shape prior needs at least {cfg.min_trusted_frames} trusted frames, got {frames.size}",
            )
        rng = np.random.default_rng(self.config.seed)
        frames = rng.permutation(frames)
        n_val = int(np.clip(round(cfg.val_fraction * frames.size), 1, frames.size - 1))
        return np.sort(frames[n_val:]), np.sort(frames[:n_val])

    def fit(self, W: np.ndarray, trusted: np.ndarray) -> ShapePriorFilter:
        """Train on ``W`` (N, V, P, 2) with ``trusted`` (N, V) samples, ``training.restarts`` times
        (the first restart's logger only); keep the lowest validation error; calibrate the threshold."""
        rt = self.config.runtime
        with _threads(rt.num_threads if rt.accelerator == "cpu" else None):
            fits = []
            for r in range(max(1, self.config.training.restarts)):
                f = self if r == 0 else ShapePriorFilter(self.config)
                fits.append(f._fit(W, trusted, restart=r))
        errors = [f.val_error for f in fits]
        best = fits[int(np.argmin(errors))]
        if best is not self:
            logger = self.logger
            self.__dict__.update(best.__dict__)
            self.logger = logger
        self.train_seconds = float(sum(f.train_seconds for f in fits))
        self.restart_errors = errors
        self.fit_summary = {} if len(errors) < 2 else {
            "restart": float(self.restart), **{f"restart{r}/val_error": float(e) for r, e in enumerate(errors)}}
        return self

    def _fit(self, W: np.ndarray, trusted: np.ndarray, restart: int = 0) -> ShapePriorFilter:
        W, trusted = _validate(W, trusted)
        # a sample with fewer than MIN_SAMPLE_JOINTS joints fixes no camera; in training, its
        # normalised 2D blows up (one two-joint flow track took the human demo's 3D from 39 mm to 230 mm)
        few = np.isfinite(W).all(-1).sum(-1) < MIN_SAMPLE_JOINTS  # (N, V)
        W = np.where(few[..., None, None], np.nan, W).astype(np.float32)
        cfg, rt = self.config.training, self.config.runtime
        # the held-out frames come from the config's seed, the same for every restart
        seed = self.config.seed + 7919 * restart
        self.restart = restart
        N, V, P, _ = W.shape
        train_f, val_f = self._split(trusted)
        Wt = np.where(trusted[:, :, None, None], W, np.nan)
        sets_W = [Wt[train_f]]
        sets_w = [np.ones((train_f.size, V), np.float32)]
        probs = [np.full(train_f.size, 1.0 / train_f.size)]
        if cfg.candidate_weight > 0:
            cand = np.setdiff1d(np.arange(N), val_f)
            cand = cand[np.isfinite(W[cand]).all(-1).any((1, 2))]
            if cand.size:
                sets_W.append(W[cand])
                sets_w.append(np.full((cand.size, V), cfg.candidate_weight, np.float32))
                probs = [
                    probs[0] * cfg.trusted_share,
                    np.full(cand.size, (1 - cfg.trusted_share) / cand.size),
                ]
        flags = [np.ones((train_f.size, V), bool)] + [np.zeros_like(x, bool) for x in sets_w[1:]]
        t0 = time.perf_counter()
        train_set = _FrameSet(np.concatenate(sets_W), np.concatenate(sets_w), np.concatenate(flags))
        val_set = _FrameSet(Wt[val_f], np.ones((val_f.size, V), np.float32), np.ones((val_f.size, V), bool))
        gen = torch.Generator().manual_seed(seed)
        sampler = WeightedRandomSampler(
            np.concatenate(probs).tolist(),
            num_samples=cfg.steps_per_epoch * cfg.batch_size,
            replacement=True,
            generator=gen,
        )
        train_dl = DataLoader(
            train_set, batch_size=None, sampler=BatchSampler(sampler, cfg.batch_size, drop_last=False)
        )
        val_dl = DataLoader(
            val_set, batch_size=None, sampler=BatchSampler(range(len(val_set)), max(1, len(val_set)), False)
        )
        torch.manual_seed(seed)
        self.module = NRSfMPrior(P, **self.config.module_kwargs())
        self.num_views = V
        self.history = train_prior(self.module, train_dl, val_dl, cfg, training_device(rt.accelerator, rt.devices),
                                   self.logger)
        self.train_seconds = time.perf_counter() - t0
        errors = [h["val_error"] for h in self.history if np.isfinite(h["val_error"])]
        self.val_error = min(errors) if errors else float("inf")  # the weights restored
        self.module = self.module.cpu().eval()
        fit_res = self.score(W, calibrated=False)
        self.joint_scale = joint_scales(fit_res.residual)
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
        with _threads(self.config.runtime.num_threads):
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
        """Write weights, config and threshold to ``path`` (a torch file, atomically)."""
        if self.module is None:
            raise RuntimeError("nothing to save: call fit() first")
        payload = {
            "state_dict": self.module.state_dict(),
            "config": self.config.to_dict(),
            "num_joints": self.module.hp.num_joints,
            "num_views": self.num_views,
            "threshold": self.threshold,
            "joint_scale": None if self.joint_scale is None else torch.as_tensor(self.joint_scale),
            "history": self.history,
        }
        with atomic_path(path) as tmp:
            torch.save(payload, tmp)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ShapePriorFilter:
        """Read a filter written by :meth:`save` (``torch.load(weights_only=True)``)."""
        path = Path(path)
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise InputError(path, "file not found") from None
        except Exception as exc:
            raise InputError(path, f"not a readable shape prior ({type(exc).__name__})") from None
        try:
            config = PriorConfig.from_dict(dict(payload["config"]))
        except (TypeError, ValueError) as exc:
            raise InputError(path, f"shape prior settings not understood ({exc}); written by another mbw version? "
                             "Fit it again") from None
        flt = cls(config)
        flt.module = NRSfMPrior(int(payload["num_joints"]), **flt.config.module_kwargs())
        flt.module.load_state_dict(payload["state_dict"])
        flt.module.eval()
        flt.num_views = payload.get("num_views")
        flt.threshold = float(payload["threshold"])
        js = payload.get("joint_scale")
        flt.joint_scale = None if js is None else js.numpy()
        flt.history = list(payload.get("history", []))
        return flt
