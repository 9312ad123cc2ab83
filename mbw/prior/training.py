"""How the shape prior is trained: a plain loop over the module's own steps
(:func:`train_prior`), on one device (:func:`training_device`) with a set number of CPU threads
(:func:`torch_threads`).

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

__all__ = ["torch_threads", "train_prior", "training_device"]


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


def train_prior(module: NRSfMPrior, train_dl: DataLoader, val_dl: DataLoader, cfg: PriorTrainingConfig,
                device: torch.device, logger: Any = None, progress: bool = False) -> list[dict[str, float]]:
    """Train ``module`` in a plain loop (the module's own ``training_step``, ``validation_step``
    and ``configure_optimizers``); returns the history, one ``{"epoch", "step", "train_loss",
    "val_error"}`` per validation.

    An epoch is one pass over ``train_dl`` (``steps_per_epoch`` batches); a validation on
    ``val_dl`` follows each complete epoch. Training stops after ``max_steps`` optimiser steps,
    ``max_epochs`` epochs, ``patience`` validations without a lower ``val_error``, or a
    non-finite one; the weights of the lowest ``val_error`` are restored at the end
    (:class:`~mbw.best_weights.BestWeights`). ``logger`` (a Lightning logger, or None) receives
    ``train_loss`` every ``steps_per_epoch`` steps and ``val_error`` after each validation;
    ``progress`` shows a progress bar of the steps.
    """
    module.to(device)
    optim = module.configure_optimizers()
    opt, sched = optim["optimizer"], optim["lr_scheduler"]["scheduler"]
    best, history, step, since_best = BestWeights(), [], 0, 0
    bar = tqdm(total=cfg.max_steps, desc="prior", unit="step", disable=not progress, leave=False)

    def on_device(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: v.to(device) for k, v in batch.items()}

    for epoch in range(cfg.max_epochs):
        module.train()
        losses: list[float] = []
        at_limit, n_batches = False, 0
        for n_batches, batch in enumerate(train_dl, 1):
            module.steps_done = step
            opt.zero_grad(set_to_none=True)
            loss = module.training_step(on_device(batch), n_batches - 1)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            bar.update()
            losses.append(float(loss.detach()))
            if logger is not None and step % cfg.steps_per_epoch == 0:
                logger.log_metrics({"train_loss": losses[-1]}, step=step)
            if step >= cfg.max_steps:
                at_limit = True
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
            since_best = 0
        else:
            since_best += 1
        if at_limit or since_best >= cfg.patience or not np.isfinite(val):
            break
    bar.close()
    best.restore(module)
    module.eval()
    return history
