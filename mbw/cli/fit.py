"""``mbw fit``: the bootstrap loop through LightningCLI.

``python -m mbw fit --config conf/demo.yaml [--trainer.default_root_dir RUN] [--resume]``

The model is the detector (any :class:`~mbw.models.detector.KeypointDetector` subclass), the
data any :class:`~mbw.datamodules.MultiViewKeypointDataModule` subclass, and the loop itself is
the :class:`~mbw.bootstrap.BootstrapCallback` in ``trainer.callbacks``. The detector's joint count
and left/right pairs are linked from the DataModule's skeleton. ``--resume`` continues the run in
``default_root_dir`` after its last completed iteration (it is ``--ckpt_path last``).
"""

from __future__ import annotations

import re
import sys
import warnings
from pathlib import Path

from jsonargparse import ArgumentError
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI

from mbw.bootstrap.callback import BootstrapCallback
from mbw.datamodules.base import MultiViewKeypointDataModule
from mbw.errors import ConfigError
from mbw.models.detector import KeypointDetector


class MBWCLI(LightningCLI):
    """LightningCLI with the skeleton linked into the detector and a resumable checkpoint."""

    def add_arguments_to_parser(self, parser) -> None:
        for src, dst in (
            ("num_joints", "num_joints"),
            ("flip_pairs", "flip_pairs"),
            ("joint_names", "joint_names"),
            ("bones", "bones"),
            ("input_size", "input_size"),
            ("heatmap_size", "heatmap_size"),
            ("sigma", "sigma"),
        ):
            parser.link_arguments(f"data.{src}", f"model.init_args.{dst}", apply_on="instantiate")

    def instantiate_trainer(self, **kwargs):
        cfg = self._get(self.config_init, "trainer", default={})
        root = Path(cfg.get("default_root_dir") or ".")
        callbacks = list(kwargs.pop("callbacks", None) or cfg.get("callbacks") or [])
        if not any(isinstance(c, BootstrapCallback) for c in callbacks):
            callbacks.append(BootstrapCallback())
        # ``last.ckpt`` after every epoch, in a fixed place, so --resume finds it
        callbacks.append(
            ModelCheckpoint(
                dirpath=root / "checkpoints",
                filename="epoch{epoch:03d}",
                save_last=True,
                save_top_k=1,
                every_n_epochs=1,
                save_on_train_epoch_end=True,
            )
        )
        return super().instantiate_trainer(callbacks=callbacks, **kwargs)

    def before_fit(self) -> None:
        """Resolve ``--ckpt_path last`` ourselves and hand the path to the bootstrap callback.

        The callback needs it in ``setup`` (before Lightning restores callback states) to know
        which iteration the run had completed; with no ``last.ckpt`` yet, the run starts afresh.
        """
        cfg = self.config_init[self.subcommand]
        ckpt = cfg.get("ckpt_path")
        resume = ckpt is not None
        if ckpt == "last":
            path = Path(self.trainer.default_root_dir) / "checkpoints" / "last.ckpt"
            ckpt = str(path) if path.is_file() else None
            if ckpt is None:
                print(f"mbw: nothing to resume in {path.parent}; starting a new run", file=sys.stderr)
            cfg["ckpt_path"] = ckpt
        for cb in self.trainer.callbacks:
            if isinstance(cb, BootstrapCallback):
                cb.check_inputs(self.datamodule)  # bad input fails here, before anything is written
                cb.resume_from, cb.resume = ckpt, resume


def main(argv: list[str]) -> int:
    args = list(argv)
    if "--resume" in args:
        args.remove("--resume")
        args += ["--ckpt_path", "last"]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*args parameter is intended to run from within Python")
        warnings.filterwarnings("ignore", message=".*isinstance\\(treespec, LeafSpec\\)")
        try:
            _run_cli(args)
        except ArgumentError as exc:  # jsonargparse: unknown key, wrong type, missing value
            where = _config_file(args)
            msg = _condense(" ".join(str(exc).split()))
            raise ConfigError(f"{where}: {msg}" if where else msg) from None
    return 0


def _condense(msg: str) -> str:
    """The informative part of a jsonargparse error about a class in a union (callbacks, data)."""
    pattern = r'Parser key "([^"]+)":.*?Problem with given class_path \'([^\']+)\': (.*?)(?: - Problem| - Expected|$)'
    m = re.match(pattern, msg)
    return f"{m.group(1)} ({m.group(2)}): {m.group(3)}" if m else msg


def _config_file(args: list[str]) -> str | None:
    """The config file(s) named on the command line, for error messages."""
    files = [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--config"]
    files += [a.split("=", 1)[1] for a in args if a.startswith("--config=")]
    return ", ".join(files) or None


def _run_cli(args: list[str]) -> None:
    MBWCLI(
        KeypointDetector,
        MultiViewKeypointDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        args=["fit", *args],
        save_config_kwargs={"overwrite": True},
        trainer_defaults={"max_epochs": 1},  # BootstrapCallback sets iterations x epochs_per_iteration
        auto_configure_optimizers=False,
        parser_kwargs={"exit_on_error": False, "fit": {"exit_on_error": False}},
    )
