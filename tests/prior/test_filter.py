"""Tests of :class:`mbw.prior.ShapePriorFilter` on a tiny synthetic non-rigid sequence: fit quality,
outlier ranking, calibration, missing views and joints."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.errors import ConfigError, InputError
from mbw.filters import FilterResult
from mbw.metrics import pa_mpjpe
from mbw.prior import PriorConfig, ShapePriorFilter


def test_fit_recovers_3d_and_reprojects(fitted, prior_config) -> None:
    flt, W, S, _ = fitted
    res = flt.score(W)
    assert isinstance(res, FilterResult)
    N, V, P, _ = W.shape
    assert res.W_hat.shape == W.shape and res.residual.shape == (N, V, P)
    assert res.score.shape == (N, V) and res.accept.shape == (N, V) and res.accept.dtype == bool
    assert res.S.shape == (N, P, 3) and res.code.shape == (N, prior_config.model.bottleneck)
    radius = np.linalg.norm(S - S.mean(1, keepdims=True), axis=-1).mean()
    assert pa_mpjpe(res.S, S) / radius < 0.25
    assert np.median(res.score) < 0.06
    assert res.accept.mean() > 0.8
    assert flt.history and {"epoch", "step", "train_loss", "val_error"} <= set(flt.history[0])
    assert flt.threshold >= prior_config.threshold.floor and np.isfinite(flt.threshold)


def test_corrupted_sample_scores_above_clean_twin(fitted) -> None:
    flt, W, _, _ = fitted
    Wc = W.copy()
    rng = np.random.default_rng(5)
    frames = rng.choice(np.arange(1, W.shape[0], 10), 8, replace=False)
    diag = np.linalg.norm(W.max(2) - W.min(2), axis=-1)  # (N, V)
    Wc[frames, 0, 3] += 0.25 * diag[frames, 0, None]
    clean, bad = flt.score(W), flt.score(Wc)
    assert (bad.score[frames, 0] > clean.score[frames, 0]).all()
    assert (bad.score[frames, 0] > 2 * np.median(clean.score)).all()
    assert not bad.accept[frames, 0].any()


def test_missing_joint_is_nan_residual_but_reprojected(fitted) -> None:
    flt, W, _, _ = fitted
    W2 = W.copy()
    W2[3, 1, 4] = np.nan
    res = flt.score(W2)
    assert np.isnan(res.residual[3, 1, 4]) and np.isfinite(res.W_hat[3, 1, 4]).all()
    assert np.isfinite(res.score[3, 1])


def test_fixed_threshold_and_too_few_trusted(prior_config, nonrigid_scene) -> None:
    W, _ = nonrigid_scene(frames=30)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[:2] = True
    with pytest.raises(InputError, match="at least 3 trusted frames, got 2"):
        ShapePriorFilter(prior_config).fit(W, trusted)
    with pytest.raises(ValueError):
        ShapePriorFilter(prior_config).fit(W[0], trusted)


def test_absent_view_and_empty_frame_are_nan(fitted) -> None:
    flt, W, _, _ = fitted
    W2 = W.copy()
    W2[5] = np.nan
    W2[6, 1] = np.nan
    res = flt.score(W2)
    assert np.isnan(res.S[5]).all() and np.isnan(res.code[5]).all() and np.isnan(res.W_hat[5]).all()
    assert np.isnan(res.W_hat[6, 1]).all() and np.isnan(res.score[6, 1]) and not res.accept[6, 1]
    assert np.isfinite(res.S[6]).all() and np.isfinite(res.score[6, 0])


def test_samples_with_fewer_than_three_joints_are_not_trained_on():
    # a two-joint sample fixes no camera, and its normalised 2D once wrecked a whole fit: training
    # with one is training without it
    from mbw.synth.scene import generate_scene

    sc = generate_scene(views=2, frames=40, seed=1)
    W = sc.W.copy()
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::5] = True
    W2 = W.copy()
    W2[7, 1, 2:] = np.nan  # two joints left in one candidate sample
    W0 = W2.copy()
    W0[7, 1] = np.nan
    cfg = PriorConfig(seed=0)
    cfg.training.max_steps = 30
    S2 = ShapePriorFilter(cfg).fit(W2, trusted).score(W).S
    S0 = ShapePriorFilter(cfg).fit(W0, trusted).score(W).S
    np.testing.assert_array_equal(S2, S0)


def test_for_run_puts_the_prior_on_the_runs_device_and_logger_and_keeps_its_settings():
    from mbw.filters import FitContext

    template = ShapePriorFilter(PriorConfig(seed=3))
    marker = object()
    run = template.for_run(FitContext(logger=marker, accelerator="cuda", devices=[1]))
    assert run is not template and run.logger is marker and run.config.seed == 3
    assert (run.config.runtime.accelerator, run.config.runtime.devices) == ("cuda", [1])
    assert template.config.runtime.accelerator == "cpu" and template.logger is None
    kept = template.for_run(FitContext(accelerator=None))  # None keeps the filter's own device
    assert kept.config.runtime == template.config.runtime
    assert template.frames_needed() == template.config.training.min_trusted_frames
    with pytest.raises(ConfigError, match="the shape prior trains on cpu, gpu, cuda, mps, auto, not on 'xla'"):
        template.for_run(FitContext(accelerator="xla"))  # a device type the prior has no training for


def test_restarts_keep_the_lowest_validation_error(nonrigid_scene, prior_config) -> None:
    from dataclasses import replace

    import torch

    torch.set_num_threads(1)
    W, _ = nonrigid_scene(frames=60)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::5] = True
    one = replace(prior_config, training=replace(prior_config.training, restarts=1, max_steps=100))
    three = replace(one, training=replace(one.training, restarts=3))
    a = ShapePriorFilter(one).fit(W, trusted)
    b = ShapePriorFilter(three).fit(W, trusted)
    assert a.restart_errors == [a.val_error] and a.restart == 0
    assert len(b.restart_errors) == 3 and len(set(b.restart_errors)) == 3  # three initialisations
    assert b.restart_errors[0] == pytest.approx(a.val_error, rel=1e-4)  # restart 0 is the single training
    assert b.val_error == min(b.restart_errors) and b.restart == int(np.argmin(b.restart_errors))
    assert b.train_seconds > a.train_seconds
    assert b.fit_summary["restart"] == b.restart and len(b.fit_summary) == 4 and not a.fit_summary


def test_upright_result_keeps_projections_and_points_the_cameras_up(fitted) -> None:
    flt, W, S, _ = fitted
    res = flt.score(W)
    R0, S0 = res.cameras["R"].copy(), res.S.copy()
    up = res.upright()
    assert up is res
    R, s, t = res.cameras["R"], res.cameras["s"], res.cameras["t"]
    before = s[..., None, None] * np.einsum("nvij,npj->nvpi", R0, S0) + t[:, :, None]
    after = s[..., None, None] * np.einsum("nvij,npj->nvpi", R, res.S) + t[:, :, None]
    np.testing.assert_allclose(after, before, atol=1e-3)
    image_up = -R[..., 1, :].mean(1)  # (N, 3)
    image_up /= np.linalg.norm(image_up, axis=-1, keepdims=True)
    np.testing.assert_allclose(image_up, np.broadcast_to([0.0, 0.0, 1.0], image_up.shape), atol=1e-5)
    radius = np.linalg.norm(S - S.mean(1, keepdims=True), axis=-1).mean()
    assert abs(pa_mpjpe(res.S, S) - pa_mpjpe(S0, S)) < 1e-3 * radius  # a rotation per frame


def test_restarts_decided_early_train_only_the_best_on_and_change_nothing_else(nonrigid_scene, prior_config) -> None:
    """``training.restart_steps``: every restart to that step, the lowest validation error so far on
    to the end, its run the same as when every restart trains to the end; at ``max_steps`` or with
    one restart, the same results bit for bit."""
    from dataclasses import replace

    import torch

    torch.set_num_threads(1)
    W, _ = nonrigid_scene(frames=60)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::5] = True

    def fit(**training) -> ShapePriorFilter:
        cfg = replace(prior_config, training=replace(prior_config.training, max_steps=100, **training))
        return ShapePriorFilter(cfg).fit(W, trusted)

    full, early = fit(restarts=3, restart_steps=None), fit(restarts=3, restart_steps=30)
    assert full.restart_steps_done == [100] * 3 and len(early.restart_steps_done) == 3
    at_40 = [min(h["val_error"] for h in hist if h["step"] <= 40) for hist in full.restart_histories]
    kept = int(np.argmin(at_40))  # steps_per_epoch 20: the decision at the validation of step 40
    assert early.restart == kept and early.restart_steps_done[kept] == 100
    assert [s for r, s in enumerate(early.restart_steps_done) if r != kept] == [40, 40]
    assert early.history == full.restart_histories[kept]  # the kept restart's run, as when all train on
    assert early.restart_errors[kept] == early.val_error == full.restart_errors[kept]
    assert early.restart_errors == [at_40[r] if r != kept else full.restart_errors[r] for r in range(3)]
    assert early.fit_summary["restart"] == kept and len(early.fit_summary) == 4
    assert early.train_seconds < full.train_seconds
    alone = ShapePriorFilter(early.config).fit_one(W, trusted, restart=kept)  # that restart alone: bit for bit
    assert alone.history == early.history and alone.threshold == early.threshold
    assert np.array_equal(alone.score(W).W_reproj, early.score(W).W_reproj)
    for same in (fit(restarts=3, restart_steps=100), fit(restarts=3, restart_steps=None)):
        assert same.restart == full.restart and same.restart_errors == full.restart_errors
        assert np.array_equal(same.score(W).W_reproj, full.score(W).W_reproj)
        assert same.threshold == full.threshold
    one, one_early = fit(restarts=1, restart_steps=None), fit(restarts=1, restart_steps=30)
    assert np.array_equal(one.score(W).W_reproj, one_early.score(W).W_reproj) and one.history == one_early.history
    assert one.history == full.restart_histories[0]  # restart 0 is the single training


def test_restart_steps_must_be_positive() -> None:
    from mbw.errors import ConfigError
    from mbw.prior import PriorTrainingConfig

    with pytest.raises(ConfigError, match="restart_steps"):
        PriorTrainingConfig(restart_steps=0)
    with pytest.raises(ValueError, match="restart_steps"):
        PriorConfig().with_overrides(["training.restart_steps=-5"])
    assert PriorConfig().with_overrides(["training.restart_steps=300"]).training.restart_steps == 300
