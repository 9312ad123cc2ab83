"""A logger for the shape prior's training in a bootstrap iteration, so its training curves land in
the run's own TensorBoard, one scalar group per iteration.

The prior's training loop (:class:`mbw.prior.training.PriorTraining`) gets a :class:`ChildLogger`;
it forwards every scalar to the outer trainer's loggers under ``PREFIX/...`` (e.g.
``prior/iter_01/train_loss`` against the prior's own step) and ignores hyperparameters, which
belong to the outer run.
"""

from __future__ import annotations

from argparse import Namespace
from collections.abc import Mapping, Sequence
from typing import Any

from lightning.pytorch.loggers import Logger
from lightning.pytorch.utilities import rank_zero_only


class ChildLogger(Logger):
    """Forwards scalars to ``parents`` with ``prefix`` (see the module docstring)."""

    def __init__(self, parents: Sequence[Logger], prefix: str) -> None:
        super().__init__()
        self.parents = list(parents)
        self.prefix = prefix.rstrip("/")

    @property
    def name(self) -> str:
        return self.prefix

    @property
    def version(self) -> str:
        return ""

    @rank_zero_only
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        scalars = {f"{self.prefix}/{k}": float(v) for k, v in metrics.items() if k != "epoch"}
        for parent in self.parents:
            parent.log_metrics(scalars, step)

    def log_hyperparams(self, params: dict[str, Any] | Namespace, *args: Any, **kwargs: Any) -> None:
        """The nested module's settings are in the run's config already."""
