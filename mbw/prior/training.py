"""How the shape prior is trained: a plain loop over the module's own steps
(:class:`PriorTraining`, which can stop after a validation and go on later), on one device
(:func:`training_device`) with a set number of CPU threads (:func:`torch_threads`).

Early stopping watches the held-out trusted frames' reprojection error, and the best weights are
restored (:class:`~mbw.best_weights.BestWeights`). The loop replaces a nested Lightning Trainer:
the same steps, optimiser and schedule, bit for bit, with about 17% less training CPU
(docs/benchmarks.md, "`mbw lift` speed: the prior's training loop").
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from mbw.best_weights import BestWeights
from mbw.models.nrsfm import NRSfMPrior
from mbw.prior.config import PriorTrainingConfig

__all__ = ["PriorTraining", "torch_threads", "training_device"]


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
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


def _rng_state(device: torch.device) -> dict[str, torch.Tensor]:
    """The random states a training step draws from on ``device`` (the CPU's, and the device's own)."""
    state = {"cpu": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    elif device.type == "mps":
        state["mps"] = torch.mps.get_rng_state()
    return state


def _set_rng_state(state: dict[str, torch.Tensor], device: torch.device) -> None:
    torch.set_rng_state(state["cpu"])
    if "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)
    if "mps" in state:
        torch.mps.set_rng_state(state["mps"])


class PriorTraining:
    """One training of ``module`` in a plain loop (the module's own ``training_step``,
    ``validation_step`` and ``optimizer_and_schedule``) that can stop after a validation and go on
    later (:meth:`run` with ``until``), the same run as without the stop, bit for bit: the
    optimiser, the schedule, the best weights, the batches and the random state (torch's global
    generators, which the steps' dropout draws from) are kept in between. A whole training is
    ``PriorTraining(...).run().finish()``.

    An epoch is one pass over ``train_dl`` (``steps_per_epoch`` batches); a validation on
    ``val_dl`` follows each complete epoch. Training ends after ``max_steps`` optimiser steps,
    ``max_epochs`` epochs, ``patience`` validations without a lower ``val_error``, or a
    non-finite one (:attr:`done`). ``logger`` (a Lightning logger, or None) receives
    ``train_loss`` every ``steps_per_epoch`` steps and ``val_error`` after each validation;
    ``progress`` shows a progress bar of the steps.

    Attributes: ``history`` (one ``{"epoch", "step", "train_loss", "val_error"}`` per validation),
    ``step`` (optimiser steps so far), ``done``, ``best_error`` (the lowest ``val_error`` so far).
    """

    def __init__(self, module: NRSfMPrior, train_dl: DataLoader, val_dl: DataLoader, cfg: PriorTrainingConfig,
                 device: torch.device, logger: Any = None, progress: bool = False) -> None:
        self.module, self.train_dl, self.val_dl, self.cfg = module, train_dl, val_dl, cfg
        self.device, self.logger, self.progress = device, logger, progress
        module.to(device)
        self.opt, self.sched = module.optimizer_and_schedule()
        self.best = BestWeights()
        self.history: list[dict[str, float]] = []
        self.step = self.epoch = self.since_best = 0
        self.done = False
        self._rng: dict[str, torch.Tensor] | None = None  # the random state at a stop

    @property
    def best_error(self) -> float:
        """The lowest finite validation error so far (inf before any)."""
        return float(self.best.key)

    def _on_device(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: v.to(self.device) for k, v in batch.items()}

    def run(self, until: int | None = None) -> PriorTraining:
        """Train to the end, or with ``until`` to the first validation at or after step ``until``."""
        cfg, module = self.cfg, self.module
        if self._rng is not None:
            _set_rng_state(self._rng, self.device)
            self._rng = None
        bar = tqdm(total=cfg.max_steps, initial=self.step, desc="prior", unit="step", disable=not self.progress,
                   leave=False)
        while not self.done and (until is None or self.step < until):
            if self.epoch >= cfg.max_epochs:
                self.done = True
                break
            module.train()
            losses: list[float] = []
            at_limit, n_batches = False, 0
            for n_batches, batch in enumerate(self.train_dl, 1):
                module.steps_done = self.step
                self.opt.zero_grad(set_to_none=True)
                loss = module.training_step(self._on_device(batch), n_batches - 1)
                loss.backward()
                self.opt.step()
                self.sched.step()
                self.step += 1
                bar.update()
                losses.append(float(loss.detach()))
                if self.logger is not None and self.step % cfg.steps_per_epoch == 0:
                    self.logger.log_metrics({"train_loss": losses[-1]}, step=self.step)
                if self.step >= cfg.max_steps:
                    at_limit = True
                    break
            if n_batches < len(self.train_dl):  # max_steps inside the epoch: no validation
                self.done = True
                break
            module.eval()
            with torch.no_grad():
                errs = [float(module.validation_step(self._on_device(b), i)) for i, b in enumerate(self.val_dl)]
            val = float(np.mean(errs)) if errs else float("nan")
            if self.logger is not None:
                self.logger.log_metrics({"val_error": val}, step=self.step)
            self.history.append({"epoch": self.epoch, "step": self.step, "train_loss": sum(losses) / len(losses)
                                 if losses else float("nan"), "val_error": val})
            self.epoch += 1
            if self.best.offer(val, module):
                self.since_best = 0
            else:
                self.since_best += 1
            if at_limit or self.since_best >= cfg.patience or not np.isfinite(val):
                self.done = True
        bar.close()
        if not self.done:
            self._rng = _rng_state(self.device)
        return self

    def finish(self) -> list[dict[str, float]]:
        """Restore the weights of the lowest validation error (the module in eval mode); the history."""
        self.best.restore(self.module)
        self.module.eval()
        return self.history

