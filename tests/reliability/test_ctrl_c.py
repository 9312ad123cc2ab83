"""Ctrl-C during ``mbw fit``, wherever it lands: exit status 1, no traceback, a last line that says
how to continue (``--resume``), nothing half-written, and the resumed run finishes.

Each run presses Ctrl-C on itself at the first call of one function (``preloaded.py``'s
``interrupt_at``), so where it lands is deterministic: in iteration 0 before the flow stage (the
outer Trainer's ``setup``), inside the nested flow and prior Trainers, in the detector's training
loop, in iteration 1's detector predictions, while the final outputs are written, and in a
function that swallows the interrupt (as a ``__del__`` would): the loop acts on it at the next
stage boundary.
"""

from __future__ import annotations

import pytest

from tests.reliability.tiny_run import TIMEOUT, corrupt_files, fit_args

pytestmark = pytest.mark.slow

#: where Ctrl-C lands -> (function whose first call presses it, swallowed there)
POINTS = {
    "setup_before_flow": ("mbw.bootstrap.callback:propagate_labels", False),
    "nested_flow_trainer": ("mbw.models.flow:FlowPropagation.predict_step", False),
    "nested_prior_trainer": ("mbw.models.nrsfm:NRSfMPrior.training_step", False),
    "detector_training": ("mbw.models.detector:KeypointDetector.training_step", False),
    "detector_predictions": ("mbw.bootstrap.callback:predict_detector", False),
    "writing_outputs": ("mbw.bootstrap.outputs:write_final", False),
    "swallowed": ("mbw.bootstrap.callback:score_candidates", True),
}

#: interrupted runs that are resumed too (the SIGKILL suite covers resuming in depth)
RESUMED = ("nested_prior_trainer", "detector_training")


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory, mbw) -> dict:
    from mbw.synth import ensure_scene

    tmp = tmp_path_factory.mktemp("ctrl_c")
    cache = tmp / "cache"
    ensure_scene(cache, views=2, frames=24, size=(96, 72), seed=0, label_fraction=0.15, progress=False)
    env = {"MBW_CACHE": str(cache)}
    names = list(POINTS)
    first = mbw.run_preloaded([fit_args(tmp / n, cache) for n in names], env=env, timeout=TIMEOUT,
                              interrupts=[{"interrupt_at": POINTS[n][0], "swallow": POINTS[n][1]} for n in names])
    left = {n: (tmp / n / "labels").exists() for n in names}  # before any resume writes them
    broken = {n: corrupt_files(tmp / n) if (tmp / n).exists() else [] for n in names}
    resumed = mbw.run_preloaded([fit_args(tmp / n, cache, "--resume") for n in RESUMED], env=env, timeout=TIMEOUT)
    return {"tmp": tmp, "first": dict(zip(names, first, strict=True)), "final_labels": left, "corrupt": broken,
            "resumed": dict(zip(RESUMED, resumed, strict=True))}


@pytest.mark.parametrize("point", list(POINTS))
def test_ctrl_c_stops_with_status_1_and_says_how_to_resume(interrupted, point: str) -> None:
    r = interrupted["first"][point]
    assert r.signalled, f"Ctrl-C was never pressed: {POINTS[point][0]} was not called"
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.rc == 1, f"exit status {r.rc} after Ctrl-C at {point}:\n{r.stderr[-3000:]}"
    assert "interrupted" in r.last_line and "--resume" in r.last_line, r.stderr[-3000:]
    run = interrupted["tmp"] / point
    assert str(run) in r.last_line
    assert not interrupted["final_labels"][point], "the run went on to write its final labels"
    assert interrupted["corrupt"][point] == []


def test_the_message_names_the_completed_iterations(interrupted) -> None:
    assert "no iteration had completed" in interrupted["first"]["nested_prior_trainer"].last_line
    assert "iterations 0-0 are saved" in interrupted["first"]["detector_training"].last_line


@pytest.mark.parametrize("point", RESUMED)
def test_resume_after_ctrl_c_finishes(interrupted, point: str) -> None:
    r = interrupted["resumed"][point]
    assert r.rc == 0, r.stderr[-3000:]
    run = interrupted["tmp"] / point
    assert (run / "labels" / "CAM_1.pkl").is_file()
    assert corrupt_files(run) == []
