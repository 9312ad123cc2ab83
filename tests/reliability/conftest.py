"""Shared fixtures of the reliability suite: a tiny synthetic scene written once per session,
a runner for ``python -m mbw ...`` subprocesses, and folder-tree hashing.

The scene (2 views x 24 frames, 96x72, 10% labeled) is the pristine input of every case; a
test that needs a damaged copy makes one with :func:`copy_tree` and damages the copy.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]

#: Wall-clock limit of one ``python -m mbw`` subprocess (the machine may be heavily shared).
DEFAULT_TIMEOUT = 240.0


@dataclass(frozen=True)
class Completed:
    """The outcome of one ``python -m mbw`` run."""

    rc: int
    stdout: str
    stderr: str
    signalled: bool = False  # a trigger's signal was sent (run_preloaded with triggers)

    def __iter__(self):  # (rc, stdout, stderr) unpacking
        return iter((self.rc, self.stdout, self.stderr))

    @property
    def last_line(self) -> str:
        """The last non-empty line of stderr ('' when there is none)."""
        lines = [ln for ln in self.stderr.splitlines() if ln.strip()]
        return lines[-1] if lines else ""


def mbw_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for an ``mbw`` subprocess: one thread, no GPU, the repo importable."""
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", CUDA_VISIBLE_DEVICES="",
               PYTHONDONTWRITEBYTECODE="1", PYTHONWARNINGS="ignore")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    if extra:
        env.update(extra)
    return env


def run_mbw(args: Sequence[str | os.PathLike], timeout: float = DEFAULT_TIMEOUT,
            env: dict[str, str] | None = None, cwd: str | os.PathLike | None = None) -> Completed:
    """Run ``python -m mbw *args`` to completion; returns (rc, stdout, stderr).

    A run that exceeds ``timeout`` seconds is killed and fails the calling test.
    """
    cmd = [sys.executable, "-m", "mbw", *map(os.fspath, args)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=mbw_env(env),
                           cwd=cwd or REPO)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"timed out after {timeout:.0f} s: {' '.join(cmd)}\n{exc.stderr}")
    return Completed(p.returncode, p.stdout, p.stderr)


def run_many(jobs: Sequence[Sequence[str | os.PathLike]], workers: int = 2,
             timeout: float = DEFAULT_TIMEOUT) -> list[Completed]:
    """Run several ``python -m mbw`` commands, ``workers`` at a time; results in job order."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(lambda a: run_mbw(a, timeout=timeout), jobs))


def run_preloaded(jobs: Sequence[Sequence[str | os.PathLike]], workers: int = 2,
                  timeout: float = DEFAULT_TIMEOUT, cwd: str | os.PathLike | None = None,
                  env: dict[str, str] | None = None,
                  triggers: Sequence[tuple[str | os.PathLike, int] | None] | None = None,
                  interrupts: Sequence[dict | None] | None = None) -> list[Completed]:
    """Run several ``mbw`` commands as children forked from one preloaded interpreter
    (``preloaded.py``: the imports are paid once); results in job order. ``triggers[k]`` =
    (file, signal) sends job k that signal as soon as the file exists; ``interrupts[k]`` =
    ``{"interrupt_at": "module:function", "swallow": bool}`` makes job k press Ctrl-C on itself
    at the first call of that function."""
    with tempfile.TemporaryDirectory(prefix="mbw-preloaded-") as tmp:
        spec = [{"argv": [os.fspath(a) for a in args], "stdout": f"{tmp}/{k}.out",
                 "stderr": f"{tmp}/{k}.err", "cwd": os.fspath(cwd or REPO)}
                for k, args in enumerate(jobs)]
        for job, trig in zip(spec, triggers or [None] * len(spec), strict=True):
            if trig is not None:
                job["trigger"], job["signal"] = os.fspath(trig[0]), int(trig[1])
        for job, intr in zip(spec, interrupts or [None] * len(spec), strict=True):
            if intr is not None:
                job.update(intr)
        request = json.dumps({"jobs": spec, "workers": workers, "timeout": timeout})
        p = subprocess.run([sys.executable, str(Path(__file__).with_name("preloaded.py"))], input=request,
                           capture_output=True, text=True, env=mbw_env(env),
                           timeout=timeout * (1 + len(spec) / max(1, workers)) + 120)
        assert p.returncode == 0, f"preloaded runner failed:\n{p.stderr[-4000:]}"
        status = json.loads(p.stdout)
        out = []
        for job, st in zip(spec, status, strict=True):
            args = " ".join(job["argv"])
            assert not st["timed_out"], f"timed out after {timeout:.0f} s: mbw {args}"
            out.append(Completed(st["rc"], Path(job["stdout"]).read_text(errors="replace"),
                                 Path(job["stderr"]).read_text(errors="replace"), st["signalled"]))
        return out


def tree_hash(root: str | os.PathLike) -> dict[str, str]:
    """Relative path -> sha256 of every file under ``root`` (folders as ``<dir>``)."""
    root = Path(root)
    out: dict[str, str] = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        out[rel] = "<dir>" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def copy_tree(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """A fresh copy of ``src`` at ``dst`` (which must not exist)."""
    return Path(shutil.copytree(src, dst))


def leftovers(folder: str | os.PathLike) -> list[str]:
    """Temporary files (``.name.*.tmp`` from :mod:`mbw.io.atomic`) left anywhere under ``folder``."""
    folder = Path(folder)
    if not folder.exists():
        return []
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if p.name.endswith(".tmp") or ".tmp-" in p.name)


@pytest.fixture(scope="session")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny synthetic scene: ``images/CAM_1..2/*.jpg``, ``annot/CAM_*.pkl``,
    ``ground_truth.npz``, ``skeleton.json``. Read-only by convention: copy before damaging."""
    from mbw.synth.scene import generate_scene, write_scene

    scene = generate_scene(views=2, frames=24, size=(96, 72), seed=0, label_fraction=0.1)
    return write_scene(scene, tmp_path_factory.mktemp("scene") / "scene")


@pytest.fixture(scope="session")
def lift_dir(tmp_path_factory: pytest.TempPathFactory, scene_dir: Path) -> Path:
    """An MBW-Zoo annotation folder for ``mbw lift`` built from the scene's ground truth:
    ``W_GT`` trusted on 6 frames (ground truth), ``W_Predictions`` on every frame (ground truth
    plus 1 px noise, one gross outlier)."""
    from mbw.io.ground_truth import load_ground_truth
    from mbw.io.zoo import make_frames, save_zoo

    W = load_ground_truth(scene_dir).W.astype(np.float64)  # (N, V, P, 2)
    rng = np.random.default_rng(0)
    W_pred = W + rng.normal(0.0, 1.0, W.shape)
    W_pred[9, 0, 3] += 30.0
    W_gt = np.full_like(W, np.nan)
    trusted = [0, 4, 8, 12, 16, 20]
    W_gt[trusted] = W[trusted]
    out = tmp_path_factory.mktemp("lift") / "annot"
    save_zoo(out, ["CAM_1", "CAM_2"], make_frames(W_gt, W_pred=W_pred))
    return out


@pytest.fixture(scope="session")
def skeleton_json(scene_dir: Path) -> Path:
    return scene_dir / "skeleton.json"


@dataclass(frozen=True)
class Helpers:
    """The helpers above, handed to tests as the ``mbw`` fixture (test modules cannot import
    this conftest under pytest's importlib mode)."""

    run = staticmethod(run_mbw)
    run_many = staticmethod(run_many)
    run_preloaded = staticmethod(run_preloaded)
    tree_hash = staticmethod(tree_hash)
    copy_tree = staticmethod(copy_tree)
    leftovers = staticmethod(leftovers)
    env = staticmethod(mbw_env)


@pytest.fixture(scope="session")
def mbw() -> Helpers:
    """``mbw.run(args) -> (rc, stdout, stderr)``, ``mbw.run_many``, ``mbw.run_preloaded``,
    ``mbw.tree_hash(dir)``, ``mbw.copy_tree(src, dst)``, ``mbw.leftovers(dir)``, ``mbw.env()``."""
    return Helpers()
