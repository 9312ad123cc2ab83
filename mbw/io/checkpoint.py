"""Loading PyTorch/Lightning checkpoints without running code from the file.

``torch.load(weights_only=True)`` admits tensors and builtin containers; Lightning checkpoints
may also hold numpy scalars and arrays (in callback states), which are admitted here too. Any
other global is refused with an :class:`~mbw.errors.InputError` naming it.
"""

from __future__ import annotations

import importlib
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbw.errors import InputError


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load(weights_only=True)`` that also admits numpy arrays and scalars (callbacks
    may store them) and refuses any other global with an InputError naming it."""
    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # not a zip checkpoint: torch.load below reports it
        names = []
    extra = []
    for name in names:
        module, _, attr = name.rpartition(".")
        if module != "numpy" and not module.startswith("numpy."):
            raise InputError(path, f"refusing to load: the checkpoint references {name}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy.core is a deprecated alias of numpy._core
            extra.append(getattr(importlib.import_module(module), attr))
    if extra:  # dtype classes are only named while unpickling a numpy dtype
        extra += [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
    with torch.serialization.safe_globals(extra):
        return torch.load(path, map_location=map_location, weights_only=True)
