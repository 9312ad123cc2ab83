"""The tiny ``mbw fit`` run the kill/resume and Ctrl-C suites interrupt, and the check that a run
directory holds no truncated or corrupt file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import yaml

from mbw.io.dlc import read_dlc_csv
from mbw.io.safe_pickle import safe_load

REPO = Path(__file__).resolve().parents[2]

TINY = [
    "--data.init_args.frames", "24", "--data.init_args.width", "96", "--data.init_args.height", "72",
    "--data.init_args.label_fraction", "0.15",
    "--bootstrap.iterations", "2",
    "--bootstrap.epochs_per_iteration", "1",
    "--trainer.limit_train_batches", "2", "--trainer.limit_val_batches", "1",
    "--bootstrap.filter.config.training.max_steps", "40",
    "--bootstrap.report", "false",
    "--trainer.enable_progress_bar", "false",
    "--model.init_args.codec.input_size", "64", "--model.init_args.codec.heatmap_size", "16",
    "--data.init_args.batch_size", "4", "--data.init_args.num_workers", "0",
]

#: kill point -> the file whose appearance triggers the signal (relative to the run directory)
KILL_POINTS = {
    "during_iteration_0": "lightning_logs",  # the logger is up; prior and flow of iteration 0 run
    "after_iteration_0": "iterations/iter_00/labels.npz",  # detector training of iteration 1
    "after_iteration_1": "iterations/iter_01/labels.npz",  # detector training of iteration 2
    "writing_outputs": "labels/CAM_1.pkl",  # the final outputs are being written
    "first_checkpoint": "checkpoints/last.ckpt",
}

TIMEOUT = 300.0


def fit_args(run: Path, cache: Path, *extra: str) -> list[str]:
    return ["fit", "--config", str(REPO / "conf" / "demo.yaml"), *TINY, "--trainer.default_root_dir", str(run),
            "--data.init_args.cache_dir", str(cache), *extra]


def corrupt_files(run: Path) -> list[str]:
    """Every file of ``run`` that does not load (``path: error``); atomic-write temporaries
    (``.name.*.tmp``) and TensorBoard event logs are not outputs and are skipped."""
    bad = []
    for p in sorted(run.rglob("*")):
        if not p.is_file() or p.name.endswith(".tmp") or p.name.startswith("events.out.tfevents"):
            continue
        try:
            if p.suffix == ".npz":
                with np.load(p, allow_pickle=False) as z:
                    for k in z.files:
                        z[k]
            elif p.suffix == ".pkl":
                safe_load(p)
            elif p.suffix == ".json":
                json.loads(p.read_text())
            elif p.suffix == ".ckpt":
                torch.load(p, map_location="cpu", weights_only=False)
            elif p.suffix == ".yaml":
                yaml.compose(p.read_text())  # Lightning tags python tuples: parse, do not construct
            elif p.suffix == ".csv" and p.parent.name == "labels":
                read_dlc_csv(p)
            elif p.suffix == ".csv":
                p.read_text().splitlines()[0]
        except Exception as exc:  # noqa: BLE001 - any failure to load is the finding
            bad.append(f"{p.relative_to(run)}: {type(exc).__name__}: {exc}")
    return bad


