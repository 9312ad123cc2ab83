"""``mbw fit``: the bootstrap loop through LightningCLI.

``python -m mbw fit --config conf/demo.yaml [--trainer.default_root_dir RUN] [--resume]``

The model is the detector (any :class:`~mbw.models.detector.KeypointDetector` subclass), the
data any :class:`~mbw.datamodules.MultiViewKeypointDataModule` subclass, and the loop itself is
the :class:`~mbw.bootstrap.BootstrapCallback`, configured in its own top-level ``bootstrap:``
section; the trainer's ``max_epochs`` and dataloader reload are derived from it. The detector's
joint count, names, bones and left/right pairs are linked from the DataModule's skeleton, and its
``schedule_epochs`` from ``bootstrap.epochs_per_iteration``; the heatmap codec (crop size, heatmap
size, sigma) is the detector's (``model.init_args.codec``), linked into the DataModule, and set there
only. A linked key set by hand to a different value than its link's is refused (one line, exit 2),
not silently overridden; the same value is fine.
``--resume`` continues the run in ``default_root_dir`` after its last completed iteration (it is
``--ckpt_path last``).
"""

from __future__ import annotations

import re
import sys
import warnings
from pathlib import Path
from typing import Any

import yaml
from jsonargparse import ArgumentError, Namespace
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI

from mbw.bootstrap.callback import BootstrapCallback
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.datamodules.base import MultiViewKeypointDataModule
from mbw.errors import ConfigError, MbwError
from mbw.interrupts import CtrlC
from mbw.models.detector import KeypointDetector
from mbw.run_dir import RunDir

#: the detector's arguments that come from the DataModule's skeleton (``data.KEY -> model.init_args.KEY``)
SKELETON_LINKS = ("num_joints", "flip_pairs", "joint_names", "bones")


class MBWCLI(LightningCLI):
    """LightningCLI with the bootstrap loop as its own section, the skeleton linked into the
    detector, the detector's codec into the DataModule, and a resumable checkpoint."""

    #: the detector's values for :data:`SKELETON_LINKS` as the config gave them (None: not given)
    _given_skeleton: dict[str, Any] = {}

    def add_arguments_to_parser(self, parser) -> None:
        # the loop is always there: its own top-level section (``--bootstrap.filter.config.training.max_steps``)
        parser.add_lightning_class_args(BootstrapCallback, "bootstrap")
        # what the loop needs of the trainer is derived here, in one place, not set by hand:
        # iterations x epochs, and fresh (epoch-seeded) crops of the current labeled set every epoch
        parser.link_arguments(("bootstrap.iterations", "bootstrap.epochs_per_iteration"), "trainer.max_epochs",
                              compute_fn=BootstrapCallback.max_epochs_for, apply_on="parse")
        parser.link_arguments("bootstrap.epochs_per_iteration", "trainer.reload_dataloaders_every_n_epochs",
                              compute_fn=BootstrapCallback.reload_every, apply_on="parse")
        # each iteration gets its own learning-rate schedule (warm-up and cosine) on its labeled set
        parser.link_arguments(("bootstrap.epochs_per_iteration", "model.init_args.schedule_epochs"),
                              "model.init_args.schedule_epochs", compute_fn=self.schedule_epochs, apply_on="parse")
        # the codec has one place, the detector; the DataModule's crops and targets take the same
        parser.link_arguments(("model.init_args.codec", "data.init_args.codec"), "data.init_args.codec",
                              compute_fn=self.detector_codec, apply_on="parse")
        # the skeleton reaches the detector by this one route
        for key in SKELETON_LINKS:
            parser.link_arguments(f"data.{key}", f"model.init_args.{key}", compute_fn=self._skeleton_link(key),
                                  apply_on="instantiate")

    @staticmethod
    def schedule_epochs(epochs_per_iteration: int, given: int | None) -> int:
        """The detector's ``schedule_epochs``: the loop's epochs per iteration. A different one
        given to the detector is refused (it would be overridden)."""
        _check_linked("model.init_args.schedule_epochs", given, epochs_per_iteration, "bootstrap.epochs_per_iteration")
        return epochs_per_iteration

    def _skeleton_link(self, key: str):
        """The link ``data.KEY -> model.init_args.KEY``: the DataModule's value, refused where the
        config gave the detector a different one (read before the classes are built)."""

        def checked(value: Any) -> Any:
            _check_linked(f"model.init_args.{key}", self._given_skeleton.get(key), value, f"data.{key}")
            return value

        checked.__name__ = f"skeleton_{key}"  # how --help names the link
        return checked

    @staticmethod
    def detector_codec(model_codec: Any, data_codec: Any) -> Any:
        """The DataModule's codec: the detector's, checked here (while parsing, before any work).
        A different one given to the DataModule is refused (it would be overridden), so a config
        cannot hold two codecs."""
        values = _codec_values(model_codec)
        try:
            HeatmapCodec(**values)
        except ConfigError as exc:
            raise ConfigError(f"model.init_args.codec: {exc}") from None
        if data_codec is not None and _codec_values(data_codec) != values:
            raise ConfigError("data.init_args.codec is the detector's codec: set model.init_args.codec instead")
        return model_codec

    def before_instantiate_classes(self) -> None:
        # the loop's settings check themselves (e.g. FlowConfig: RAFT needs weights) before the
        # DataModule (which may generate a scene) or the detector is built
        cfg = self.config[self.subcommand] if self.subcommand else self.config
        BootstrapCallback.check_settings(cfg["bootstrap"].as_dict())
        model = cfg.get("model.init_args")
        if model is not None:
            codec = model.get("codec")
            KeypointDetector.check_settings(schedule_epochs=model.get("schedule_epochs"),
                                            head_channels=model.get("head_channels"),
                                            input_size=_codec_values(codec).get("input_size") if codec else None)
        # what the config gave the detector for the skeleton's keys, before the links set them
        self._given_skeleton = {key: cfg.get(f"model.init_args.{key}") for key in SKELETON_LINKS}

    def instantiate_trainer(self, **kwargs):
        cfg = self._get(self.config_init, "trainer", default={})
        run = RunDir(cfg.get("default_root_dir") or ".")
        callbacks = list(kwargs.pop("callbacks", None) or [])
        if any(isinstance(c, BootstrapCallback) for c in cfg.get("callbacks") or []):
            raise ConfigError("the bootstrap loop is configured in the top-level 'bootstrap:' section, "
                              "not in trainer.callbacks")
        # ``last.ckpt`` after every epoch, in a fixed place, so --resume finds it
        callbacks.append(
            ModelCheckpoint(
                dirpath=run.checkpoints,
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
            path = RunDir(self.trainer.default_root_dir).last_checkpoint
            ckpt = str(path) if path.is_file() else None
            if ckpt is None:
                print(f"mbw: nothing to resume in {path.parent}; starting a new run", file=sys.stderr)
            cfg["ckpt_path"] = ckpt
        loop = self._get(self.config_init, "bootstrap")
        loop.check_inputs(self.datamodule)  # bad input fails here, before anything is written
        loop.resume_from, loop.resume = ckpt, resume


def main(argv: list[str]) -> int:
    args = list(argv)
    if "--resume" in args:
        args.remove("--resume")
        args += ["--ckpt_path", "last"]
    with warnings.catch_warnings(), CtrlC() as ctrl_c:
        warnings.filterwarnings("ignore", message=".*args parameter is intended to run from within Python")
        warnings.filterwarnings("ignore", message=".*isinstance\\(treespec, LeafSpec\\)")
        try:
            _run_cli(args)
        except (ArgumentError, ValueError) as exc:
            # jsonargparse: an unknown key, a wrong type, a missing value (ArgumentError), or a check
            # of ours that failed while it parsed or instantiated a class (raised from our error)
            ours = _our_error(exc)
            if ours is None and not isinstance(exc, ArgumentError):
                raise
            where = _config_file(args)
            msg = str(ours) if ours is not None else _condense(" ".join(str(exc).split()))
            raise ConfigError(f"{where}: {msg}" if where else msg) from None
        except (KeyboardInterrupt, SystemExit):
            # Lightning turns Ctrl-C into sys.exit(1), also in the nested prior/flow Trainers
            if not ctrl_c.requested:
                raise
        if ctrl_c.requested:  # wherever it landed, even where something swallowed it
            print(_interrupted_message(args), file=sys.stderr)
            return 1
    return 0


def _interrupted_message(args: list[str]) -> str:
    """What Ctrl-C left and how to continue, from the run directory named by the command line."""
    run = _run_dir(args)
    done = RunDir(run).completed_iterations() if run is not None else []
    where = RunDir(run if run is not None else "RUN")
    saved = (f"iterations 0-{done[-1]} are saved in {where.iterations}" if done
             else "no iteration had completed")
    cmd = " ".join(["python -m mbw fit", *(a for a in args if a not in ("--ckpt_path", "last")), "--resume"])
    return f"mbw: interrupted: {saved}; continue with the same command plus --resume: {cmd}"


def _run_dir(args: list[str]) -> Path | None:
    """``--trainer.default_root_dir`` from the command line, else from the config file(s)."""
    for i, a in enumerate(args):
        if a == "--trainer.default_root_dir" and i + 1 < len(args):
            return Path(args[i + 1])
        if a.startswith("--trainer.default_root_dir="):
            return Path(a.split("=", 1)[1])
    found = None
    for name in (_config_file(args) or "").split(", "):
        try:
            cfg = yaml.safe_load(Path(name).read_text()) if name else None
        except (OSError, yaml.YAMLError):
            continue
        root = (cfg or {}).get("trainer", {}).get("default_root_dir") if isinstance(cfg, dict) else None
        found = Path(root) if root else found
    return found


def _check_linked(target: str, given: Any, linked: Any, source: str) -> None:
    """Refuse a value given for a link ``target`` that differs from the ``linked`` one (from
    ``source``); the same value, or none (None), is fine."""
    if given is not None and _plain(given) != _plain(linked):
        raise ConfigError(f"{target} is {_plain(given)} but is linked from {source}, which is {_plain(linked)}: "
                          f"leave {target} out")


def _plain(value: Any) -> Any:
    """Lists for tuples, all the way down (a config's [[0, 1]] and a skeleton's ((0, 1),) compare)."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _codec_values(value: Any) -> dict[str, Any]:
    """A parsed codec's fields: jsonargparse gives a codec as a Namespace of its fields, or once
    linked into the DataModule's optional one, with ``class_path`` and ``init_args``."""
    values = value.as_dict() if isinstance(value, Namespace) else dict(value)
    values = values.get("init_args", values)
    return {k: v for k, v in values.items() if not k.startswith("__")}


def _our_error(exc: BaseException) -> MbwError | None:
    """The :class:`~mbw.errors.MbwError` that ``exc`` was raised from, if any."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, MbwError):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None


def _condense(msg: str) -> str:
    """The informative part of a jsonargparse error about a class in a union (callbacks, data), or
    about a key that is derived from others (a link target)."""
    link = re.search(r"argument \w+\(([^)]*)\) --> ([\w.]+)", msg)
    if link:
        return f"{link.group(2)} is derived from {link.group(1)}: set those instead"
    link = re.search(r'Linked "([\w.]+)" must be given via "([^"]+)"', msg)
    if link:
        return f"{link.group(1)} is derived from {link.group(2)}: set those instead"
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
        auto_configure_optimizers=False,
        parser_kwargs={"exit_on_error": False, "fit": {"exit_on_error": False}},
    )
