"""The lift's pieces without the command: trusted frames from a file, trust from likelihoods, the
rounds (the whole lift: tests/cli/test_lift.py through ``mbw lift``)."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.lifting import (
    LIFT_MAX_STEPS,
    LIFT_RESTART_STEPS,
    fit_rounds,
    lift_prior_config,
    read_trusted_frames,
    trust_by_likelihood,
)
from mbw.prior import PriorConfig


def test_trusted_frames_are_read_sorted_once_and_in_range(tmp_path):
    p = tmp_path / "t.txt"
    p.write_text("4, 1\n4 0")
    assert read_trusted_frames(p, 5).tolist() == [0, 1, 4]
    p.write_text("1 5")
    with pytest.raises(InputError, match="frame index 5 is out of range for 5 frames"):
        read_trusted_frames(p, 5)
    p.write_text("1 x")
    with pytest.raises(InputError, match="expected integer frame indices"):
        read_trusted_frames(p, 5)


def test_trust_by_likelihood_needs_every_joint_present_and_likely(tmp_path):
    W = np.zeros((3, 1, 2, 2))
    W[2, 0, 1] = np.nan
    lik = np.array([[[0.99, 0.96]], [[0.99, 0.5]], [[0.99, 0.99]]])
    trusted, note = trust_by_likelihood(W, lik, 0.95, tmp_path)
    assert trusted[:, 0].tolist() == [True, False, False]
    assert "trusting the 1 of 3 samples" in note
    with pytest.raises(InputError, match="--trust-likelihood must be in"):
        trust_by_likelihood(W, lik, 0.0, tmp_path)


def test_the_lift_decides_its_restarts_early_and_the_loop_does_not():
    cfg = lift_prior_config(seed=4)
    assert cfg.seed == 4 and cfg.training.restart_steps == LIFT_RESTART_STEPS == 200
    # the shorter schedule, its candidates' loss annealed over the same share of it as the code's
    assert (cfg.training.max_steps, cfg.training.anneal_steps) == (LIFT_MAX_STEPS, 375) == (2500, 375)
    assert PriorConfig().training.max_steps == 4000  # the loop's and zoo.yaml's
    assert PriorConfig().training.restart_steps is None  # the loop's prior: every restart to the end
    assert cfg.with_overrides(["training.restart_steps=null"]).training.restart_steps is None  # --prior-set


def test_rounds_below_one_are_refused():
    with pytest.raises(ValueError, match="rounds must be at least 1"):
        fit_rounds(np.zeros((4, 2, 3, 2)), np.ones((4, 2), bool), PriorConfig(), rounds=0)
