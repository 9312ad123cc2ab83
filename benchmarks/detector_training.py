"""Detector training outside the bootstrap loop, for the detector benchmarks and tests: a Trainer
that keeps the best ``val/pck`` checkpoint, and the CPU/GPU presets the benchmarks compare."""

from __future__ import annotations

import os
from dataclasses import fields, replace
from typing import Any, TypeVar

import lightning as L
import torch

from mbw.codecs.heatmaps import HeatmapCodec

T = TypeVar("T")


def parse_setting(base: T, text: str) -> T:
    """``base`` (a dataclass of a benchmark's settings) with the overrides of ``text``, a
    comma-separated ``key=value`` list (``"backbone=hrnet_tiny_w8,epochs=6"``)."""
    types = {f.name: f.type for f in fields(base)}  # type: ignore[arg-type]
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, value = item.partition("=")
        if key not in types:
            raise SystemExit(f"unknown setting {key!r}; choose from {', '.join(types)}")
        kind = {"int": int, "float": float, "bool": lambda v: v.lower() in ("1", "true", "yes")}.get(
            str(types[key]), str)
        base = replace(base, **{key: kind(value)})  # type: ignore[type-var]
    return base


#: detector settings for the 2-core CPU demo (see docs/benchmarks.md)
CPU_PRESET: dict[str, Any] = dict(backbone="hrnet_tiny_w16", codec=HeatmapCodec(128, 32, 1.5), lr=2e-3)
#: detector settings for GPU runs (HRNet-W32, 256x256 crops, 64x64 heatmaps, as in the paper)
GPU_PRESET: dict[str, Any] = dict(backbone="hrnet_w32", codec=HeatmapCodec(256, 64, 2.0))


def detector_trainer(
    max_epochs: int,
    out_dir: str | os.PathLike,
    accelerator: str = "auto",
    logger: Any = False,
    progress: bool = True,
    **kwargs: Any,
) -> L.Trainer:
    """A Trainer for the detector: checkpoints to ``out_dir`` keeping the best ``val/pck``
    (and the last), bf16 mixed precision on GPU, 32-bit on CPU."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    gpu = accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())
    ckpt = ModelCheckpoint(
        dirpath=out_dir,
        monitor="val/pck",
        mode="max",
        save_last=True,
        filename="detector-{epoch:03d}",
        auto_insert_metric_name=False,
    )
    return L.Trainer(
        max_epochs=max_epochs,
        accelerator=accelerator,
        precision="bf16-mixed" if gpu else "32-true",
        logger=logger,
        callbacks=[ckpt, *kwargs.pop("callbacks", [])],
        enable_progress_bar=progress,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=kwargs.pop("log_every_n_steps", 10),
        default_root_dir=str(out_dir),
        **kwargs,
    )
