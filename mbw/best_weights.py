"""The best weights seen so far by a monitored value, kept on the CPU and restored at the end: model
selection on held-out data, shared by the shape prior's training (:mod:`mbw.prior`) and
the bootstrap loop's detector iterations (:class:`~mbw.bootstrap.callback.BootstrapCallback`)."""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["BestWeights"]


class BestWeights:
    """A copy of a module's ``state_dict`` at its lowest ``key`` so far (any comparable value: a
    float, or a tuple that breaks ties), detached and on the CPU.

    Attributes: ``key`` (the best key; before any offer ``worst``, e.g. ``(inf, inf)`` for tuple
    keys) and ``state`` (the weights; None before any offer)."""

    def __init__(self, worst: Any = float("inf")) -> None:
        self.key: Any = worst
        self.state: dict[str, torch.Tensor] | None = None

    def offer(self, key: Any, module: torch.nn.Module) -> bool:
        """Keep ``module``'s weights if ``key`` is strictly lower than the best so far; True if kept."""
        if not key < self.key:
            return False
        self.key = key
        self.state = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
        return True

    def restore(self, module: torch.nn.Module) -> bool:
        """Load the kept weights into ``module`` (nothing kept: leave it as is); True if loaded."""
        if self.state is None:
            return False
        module.load_state_dict(self.state)
        return True
