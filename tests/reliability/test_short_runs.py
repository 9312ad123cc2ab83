"""Valid but extreme options end cleanly: ``lift`` with fewer training steps than one
validation epoch (no validation error exists yet; this used to end in a RuntimeError
traceback from early stopping) and with a single step."""

from __future__ import annotations

from pathlib import Path

import pytest

from mbw.io.zoo import load_zoo

STEPS = ["1", "20"]


@pytest.fixture(scope="module")
def lifted(tmp_path_factory, lift_dir: Path, mbw) -> dict:
    tmp = tmp_path_factory.mktemp("short")
    jobs = [["lift", "--input", lift_dir, "--output", tmp / s, "--max-steps", s] for s in STEPS]
    return {s: (tmp / s, r) for s, r in zip(STEPS, mbw.run_preloaded(jobs), strict=True)}


@pytest.mark.parametrize("steps", STEPS)
def test_lift_shorter_than_an_epoch(lifted, steps: str) -> None:
    out, r = lifted[steps]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.rc == 0, r.stderr[-3000:]
    z = load_zoo(out)
    assert z.num_frames == 24 and z.S_pred is not None and z.confidence is not None
