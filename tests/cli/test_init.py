"""The ``mbw`` entry point itself: ``--help`` and ``--version``."""

from __future__ import annotations

import importlib.metadata

import pytest

import mbw
from mbw.cli import SUBCOMMANDS, main


def test_version_is_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"mbw {mbw.__version__}"


def test_installed_metadata_has_the_same_version():
    """pyproject.toml takes its version from ``mbw.__version__``: one home."""
    assert importlib.metadata.version("mbw") == mbw.__version__


def test_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--version" in out
    for name in SUBCOMMANDS:
        assert name in out
