"""A trained shape prior on disk: weights, settings, threshold and per-joint scales in one torch
file (:func:`save_prior`, written atomically), read back with ``weights_only=True``
(:func:`load_prior`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from mbw.errors import InputError
from mbw.io.atomic import atomic_path
from mbw.models.nrsfm import NRSfMPrior
from mbw.prior.config import PriorConfig

__all__ = ["load_prior", "save_prior"]


def save_prior(flt: Any, path: str | os.PathLike) -> None:
    """Write a fitted :class:`~mbw.prior.filter.ShapePriorFilter` ``flt`` to ``path``."""
    if flt.module is None:
        raise RuntimeError("nothing to save: call fit() first")
    payload = {
        "state_dict": flt.module.state_dict(),
        "config": flt.config.to_dict(),
        "num_joints": flt.module.num_joints,
        "num_views": flt.num_views,
        "threshold": flt.threshold,
        "joint_scale": None if flt.joint_scale is None else torch.as_tensor(flt.joint_scale),
        "history": flt.history,
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_prior(path: str | os.PathLike, cls: type) -> Any:
    """The filter (an instance of ``cls``, :class:`~mbw.prior.filter.ShapePriorFilter`) that
    :func:`save_prior` wrote to ``path``; a missing or unreadable file, or settings of another
    version, are an :class:`~mbw.errors.InputError`."""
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
    flt.module = NRSfMPrior(int(payload["num_joints"]), flt.config.model, flt.config.training)
    flt.module.load_state_dict(payload["state_dict"])
    flt.module.eval()
    flt.num_views = payload.get("num_views")
    flt.threshold = float(payload["threshold"])
    js = payload.get("joint_scale")
    flt.joint_scale = None if js is None else js.numpy()
    flt.history = list(payload.get("history", []))
    return flt
