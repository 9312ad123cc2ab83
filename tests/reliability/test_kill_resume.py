"""Killing ``mbw fit`` and resuming it: SIGKILL at several points of a tiny run (during
iteration 0's prior and flow, right after iteration 0 is saved, when the first Lightning
checkpoint appears, while the final outputs are written), then ``--resume``: the run finishes,
its final labels load, no file of the run directory is truncated or corrupt, and the result is
compared with an uninterrupted run of the same seed. Ctrl-C is tested in ``test_ctrl_c.py``.

All runs are real processes on the demo config shrunk to a 2-view, 24-frame, 96x72 scene (15%
of frames labeled: the prior needs 3 trusted frames, 10% gives 2), two at a time, forked from
one preloaded interpreter (``preloaded.py``; it sends the signal the moment the trigger file
appears); one more uninterrupted run through a plain ``python -m mbw fit`` checks that the
forked children compute exactly what the real entry point does.
"""

from __future__ import annotations

import signal
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from mbw.io.zoo import load_zoo
from tests.reliability.tiny_run import KILL_POINTS, TIMEOUT, corrupt_files, fit_args

pytestmark = pytest.mark.slow

@dataclass
class Outcome:
    """One interrupted run: the signal's effect, the files it left, and the resume."""

    run: Path
    signalled: bool
    rc_signalled: int
    stderr_signalled: str
    corrupt_after_kill: list[str] = field(default_factory=list)
    files_after_kill: list[str] = field(default_factory=list)
    rc: int | None = None  # of the resume
    stderr: str = ""


@pytest.fixture(scope="module")
def runs(tmp_path_factory, mbw) -> dict:
    """An uninterrupted run (forked from the preloaded interpreter, and once more as a plain
    ``python -m mbw fit``), one SIGKILL + ``--resume`` per kill point."""
    from mbw.synth import ensure_scene

    tmp = tmp_path_factory.mktemp("kill")
    cache = tmp / "cache"
    # the scene every run reads, cached once (what the DataModule would do on the first run)
    ensure_scene(cache, views=2, frames=24, size=(96, 72), seed=0, label_fraction=0.15, progress=False)
    env = {"MBW_CACHE": str(cache)}
    names = list(KILL_POINTS)
    signals = [(tmp / n / KILL_POINTS[n], signal.SIGKILL) for n in KILL_POINTS]
    first = mbw.run_preloaded([fit_args(tmp / "reference", cache)] + [fit_args(tmp / n, cache) for n in names],
                              env=env, triggers=[None, *signals], timeout=TIMEOUT)
    outcomes = {}
    for n, r in zip(names, first[1:], strict=True):
        o = Outcome(run=tmp / n, signalled=r.signalled, rc_signalled=r.rc, stderr_signalled=r.stderr)
        if o.run.exists():
            o.corrupt_after_kill = corrupt_files(o.run)
            o.files_after_kill = sorted(p.relative_to(o.run).as_posix() for p in o.run.rglob("*")
                                        if p.is_file() and "lightning_logs" not in p.parts)
        outcomes[n] = o
    with ThreadPoolExecutor(max_workers=1) as pool:  # the plain entry point beside the resumes
        real = pool.submit(mbw.run, fit_args(tmp / "reference_real", cache), TIMEOUT, env)
        resumed = mbw.run_preloaded([fit_args(tmp / n, cache, "--resume") for n in names], env=env,
                                    timeout=TIMEOUT)
        real_result = real.result()
    for n, r in zip(names, resumed, strict=True):
        outcomes[n].rc, outcomes[n].stderr = r.rc, r.stderr
    return {"reference": (tmp / "reference", first[0]), "reference_real": (tmp / "reference_real", real_result),
            **outcomes}


def _final(run: Path):
    return load_zoo(run / "labels")


def _difference(a: Path, b: Path) -> tuple[float, float]:
    """(max |W_Predictions a - b| in pixels, share of samples with the same confidence)."""
    z, zr = _final(a), _final(b)
    both = np.isfinite(z.W_pred).all(-1) & np.isfinite(zr.W_pred).all(-1)
    err = np.abs(z.W_pred - zr.W_pred)[both]
    return float(err.max(initial=0.0)), float((z.confidence == zr.confidence).mean())


def test_reference_run_finishes(runs) -> None:
    for key in ("reference", "reference_real"):
        run, r = runs[key]
        assert r.rc == 0, r.stderr[-3000:]
        assert corrupt_files(run) == []
        z = _final(run)
        assert z.num_views == 2 and z.num_frames == 24 and z.W_pred is not None
    # a child forked from the preloaded interpreter computes what `python -m mbw fit` does
    assert _difference(runs["reference"][0], runs["reference_real"][0]) == (0.0, 1.0)


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_sigkill_then_resume_finishes_intact(runs, point: str) -> None:
    out = runs[point]
    assert out.signalled, f"the run ended before {KILL_POINTS[point]} appeared"
    assert out.rc_signalled == -signal.SIGKILL
    assert out.corrupt_after_kill == [], "a file was left truncated or corrupt by the kill"
    assert out.rc == 0, f"--resume failed:\n{out.stderr[-3000:]}"
    assert "Traceback" not in out.stderr
    assert corrupt_files(out.run) == []
    z, zr = _final(out.run), _final(runs["reference"][0])
    assert z.view_names == zr.view_names and z.W_pred.shape == zr.W_pred.shape
    # manual labels are the input's, bit for bit, whatever happened in between
    assert np.array_equal(z.W_gt, zr.W_gt, equal_nan=True)


@pytest.mark.parametrize("point", list(KILL_POINTS))
def test_resumed_result_equals_uninterrupted(runs, point: str) -> None:
    """Resumed from iteration files or from a mid-run ``last.ckpt``: bit-identical labels."""
    out = runs[point]
    assert out.rc == 0
    worst, agree = _difference(out.run, runs["reference"][0])
    print(f"{point}: max |dW| {worst:.4f} px, confidence agreement {agree:.3f}")
    assert agree == 1.0 and worst <= 1e-3


def test_resume_continues_after_the_last_completed_iteration(runs) -> None:
    out = runs["after_iteration_1"]
    assert any("resuming after iteration" in ln for ln in out.stderr.splitlines()), out.stderr[-2000:]
