"""The ``mbw`` command line: ``fit`` through LightningCLI, the other subcommands through argparse.

Every subcommand module in this package exposes ``add_arguments(parser)`` and ``run(args) -> int``.
A :class:`~mbw.errors.MbwError` anywhere becomes one line on stderr and exit code 2, and so does
an ``OSError`` while writing outputs (``mbw: error: cannot write FILE: No space left on device``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence

from mbw import __version__
from mbw.allocator import keep_freed_memory
from mbw.errors import MbwError

#: subcommand -> (module, one-line help). ``fit`` is handled by LightningCLI.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "fit": ("mbw.cli.fit", "run the bootstrap loop (LightningCLI: --config conf/demo.yaml)"),
    "synth": ("mbw.cli.synth", "write a synthetic multi-view scene in the MBW-Zoo layout"),
    "lift": ("mbw.cli.lift", "3D and outlier flags for multi-view 2D keypoints (no calibration)"),
    "track": ("mbw.cli.track", "propagate manual labels through the video with optical flow"),
    "predict": ("mbw.cli.predict", "run a trained detector on new videos or frame folders"),
    "evaluate": ("mbw.cli.evaluate", "score a run directory against ground truth"),
    "label": ("mbw.cli.label", "label frames in the browser, with multi-view suggestions; review a run"),
    "import": ("mbw.cli.importer", "DeepLabCut, SLEAP, NWB, COCO or Lightning Pose labels to an MBW-Zoo folder"),
    "sync": ("mbw.cli.sync", "frame offsets (and drift) between views from audio or motion, to sync.json"),
    "export": ("mbw.cli.export", "a run's final labels as .slp, NWB, a DeepLabCut project, COCO or 3D CSV"),
}


#: the commands that train or run networks: their steps' freed memory is kept for the next step
#: (:func:`~mbw.allocator.keep_freed_memory`); the others (the labeling server among them) leave
#: the C allocator as it is
KEEP_FREED_MEMORY = frozenset({"fit", "lift", "track", "predict"})


def _available() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (module, help_) in SUBCOMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = (module, help_)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mbw",
        description="Multi-view bootstrapping: label articulated objects in video from a few clicks.",
    )
    parser.add_argument("--version", action="version", version=f"mbw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in _available().items():
        p = sub.add_parser(name, help=help_, description=help_, add_help=name != "fit")
        if name != "fit":
            importlib.import_module(module).add_arguments(p)
    return parser


def _fail(message: str) -> int:
    print(f"mbw: error: {message}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in KEEP_FREED_MEMORY:
        keep_freed_memory()  # training steps reuse freed memory instead of page-faulting it back in
    try:
        if argv and argv[0] == "fit" and "fit" in _available():
            return importlib.import_module(SUBCOMMANDS["fit"][0]).main(argv[1:])
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 0
        return int(importlib.import_module(SUBCOMMANDS[args.command][0]).run(args) or 0)
    except MbwError as exc:
        return _fail(str(exc))
    except OSError as exc:  # reading problems are InputErrors, so this is an output failing
        where = f" {exc.filename}" if exc.filename else ""
        return _fail(f"cannot write{where}: {exc.strerror or exc}")
    except KeyboardInterrupt:
        print("mbw: interrupted", file=sys.stderr)
        return 130
