"""Tests of the shape prior's functional API (:class:`mbw.prior.ShapePriorFilter`) on a tiny
synthetic non-rigid sequence: fit quality, outlier ranking, calibration, persistence."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbw.errors import InputError
from mbw.filters import FilterResult
from mbw.metrics import pa_mpjpe
from mbw.prior import PriorConfig, PriorModelConfig, PriorTrainingConfig, ShapePriorFilter


def nonrigid_scene(
    frames: int = 120, views: int = 2, joints: int = 10, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Random linear shape basis (K=2) + static random cameras + weak projection: W, S."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(joints, 3))
    basis = rng.normal(size=(2, joints, 3)) * 0.4
    t = np.linspace(0, 4 * np.pi, frames)
    coef = np.stack([np.sin(0.7 * t), np.cos(1.3 * t + 1)], 1)
    S = base + np.einsum("nk,kpd->npd", coef, basis)
    Ws = []
    for _ in range(views):
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        Ws.append(100 * S @ q[:2].T + 300 + rng.normal(size=2) * 20)
    W = np.stack(Ws, 1) + rng.normal(size=(frames, views, joints, 2)) * 0.3
    return W.astype(np.float32), S.astype(np.float32)


CFG = PriorConfig(seed=0, model=PriorModelConfig(dims=(48, 24)),
                  training=PriorTrainingConfig(lr=1e-2, max_steps=400, steps_per_epoch=20, patience=100,
                                               batch_size=48))


@pytest.fixture(scope="module")
def fitted() -> tuple[ShapePriorFilter, np.ndarray, np.ndarray, np.ndarray]:
    torch.set_num_threads(1)
    W, S = nonrigid_scene()
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::10] = True  # 12 frames
    return ShapePriorFilter(CFG).fit(W, trusted), W, S, trusted


def test_fit_recovers_3d_and_reprojects(fitted) -> None:
    flt, W, S, _ = fitted
    res = flt.score(W)
    assert isinstance(res, FilterResult)
    N, V, P, _ = W.shape
    assert res.W_hat.shape == W.shape and res.residual.shape == (N, V, P)
    assert res.score.shape == (N, V) and res.accept.shape == (N, V) and res.accept.dtype == bool
    assert res.S.shape == (N, P, 3) and res.code.shape == (N, CFG.model.bottleneck)
    radius = np.linalg.norm(S - S.mean(1, keepdims=True), axis=-1).mean()
    assert pa_mpjpe(res.S, S) / radius < 0.25
    assert np.median(res.score) < 0.06
    assert res.accept.mean() > 0.8
    assert flt.history and {"epoch", "step", "train_loss", "val_error"} <= set(flt.history[0])
    assert flt.threshold >= CFG.threshold.floor and np.isfinite(flt.threshold)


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


def test_save_load_roundtrip(fitted, tmp_path) -> None:
    flt, W, _, _ = fitted
    path = tmp_path / "prior.pt"
    flt.save(path)
    again = ShapePriorFilter.load(path)
    a, b = flt.score(W[:20]), again.score(W[:20])
    np.testing.assert_allclose(a.score, b.score, atol=1e-5)
    assert again.threshold == flt.threshold and again.config == flt.config


def test_fixed_threshold_and_too_few_trusted() -> None:
    W, _ = nonrigid_scene(frames=30)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[:2] = True
    with pytest.raises(InputError, match="at least 3 trusted frames, got 2"):
        ShapePriorFilter(CFG).fit(W, trusted)
    with pytest.raises(ValueError):
        ShapePriorFilter(CFG).fit(W[0], trusted)


def test_load_rejects_garbage(tmp_path) -> None:
    p = tmp_path / "bad.pt"
    p.write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="bad.pt"):
        ShapePriorFilter.load(p)


def test_absent_view_and_empty_frame_are_nan(fitted) -> None:
    flt, W, _, _ = fitted
    W2 = W.copy()
    W2[5] = np.nan
    W2[6, 1] = np.nan
    res = flt.score(W2)
    assert np.isnan(res.S[5]).all() and np.isnan(res.code[5]).all() and np.isnan(res.W_hat[5]).all()
    assert np.isnan(res.W_hat[6, 1]).all() and np.isnan(res.score[6, 1]) and not res.accept[6, 1]
    assert np.isfinite(res.S[6]).all() and np.isfinite(res.score[6, 0])


def test_config_defaults_agree_with_the_module() -> None:
    """One set of defaults: NRSfMPrior built without arguments is the prior PriorConfig() trains."""
    import inspect

    from mbw.models.nrsfm import NRSfMPrior

    defaults = {k: p.default for k, p in inspect.signature(NRSfMPrior.__init__).parameters.items()
                if p.default is not inspect.Parameter.empty}
    kwargs = PriorConfig().module_kwargs()
    assert set(kwargs) == set(defaults)
    for key, value in kwargs.items():
        assert tuple(defaults[key]) == value if key == "dims" else defaults[key] == value, key


def test_config_round_trips_through_a_dict_and_rejects_unknown_parts() -> None:
    d = CFG.to_dict()
    assert PriorConfig.from_dict(d) == CFG
    with pytest.raises(ValueError, match="max_steps"):
        PriorConfig.from_dict({"max_steps": 10})  # the flat layout of older versions


def test_with_overrides_parses_by_field_type_and_rejects_unknown_names() -> None:
    cfg = PriorConfig().with_overrides(["model.dims=96,48,24", "training.lr=0.01", "seed=3",
                                        "scoring.standardize=false", "scoring.denoise_factor=none"])
    assert cfg.model.dims == (96, 48, 24) and cfg.training.lr == 0.01 and cfg.seed == 3
    assert cfg.scoring.standardize is False and cfg.scoring.denoise_factor is None
    assert PriorConfig().model.dims == (256, 128, 64)  # a copy: the default is untouched
    for bad in ("model.nope=1", "nope.dims=1", "training.max_steps=x", "model", "scoring.standardize=maybe",
                "model.shape_rank=3", "training.distill_weight=1", "scoring.mode=view"):
        with pytest.raises(ValueError, match="prior setting"):
            PriorConfig().with_overrides([bad])


def test_with_overrides_checks_choices_like_the_config_does() -> None:
    """``PART.FIELD=VALUE`` (``mbw lift --prior``) rejects what ``mbw fit`` rejects at parse time."""
    assert PriorConfig().with_overrides(["training.loss=l2", "scoring.reduce=q90"]).training.loss == "l2"
    for bad, says in (("training.loss=l1", "choose one of gm, huber, l2"), ("model.code_head=mlp", "factor, gram"),
                      ("scoring.reduce=median", "unknown score reduction"), ("threshold.mode=iqr", "quantile")):
        with pytest.raises(ValueError, match=says):
            PriorConfig().with_overrides([bad])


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
    from mbw.prior import PriorConfig, ShapePriorFilter

    template = ShapePriorFilter(PriorConfig(seed=3))
    marker = object()
    run = template.for_run(FitContext(logger=marker, accelerator="cuda", devices=[1]))
    assert run is not template and run.logger is marker and run.config.seed == 3
    assert (run.config.runtime.accelerator, run.config.runtime.devices) == ("cuda", [1])
    assert template.config.runtime.accelerator == "cpu" and template.logger is None
    kept = template.for_run(FitContext(accelerator=None))  # None keeps the filter's own device
    assert kept.config.runtime == template.config.runtime
    assert template.frames_needed() == template.config.training.min_trusted_frames


def test_restarts_keep_the_lowest_validation_error() -> None:
    from dataclasses import replace

    torch.set_num_threads(1)
    W, _ = nonrigid_scene(frames=60)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::5] = True
    one = replace(CFG, training=replace(CFG.training, restarts=1, max_steps=100))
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


def test_the_device_follows_the_accelerator_and_devices() -> None:
    from mbw.prior import training_device

    assert training_device("cpu", 1) == torch.device("cpu")
    assert training_device("gpu", [1]) == torch.device("cuda", 1)  # a DDP rank's own device
    assert training_device("cuda", 1) == torch.device("cuda", 0)
    assert training_device("auto", 1).type == ("cuda" if torch.cuda.is_available() else
                                               "mps" if torch.backends.mps.is_available() else "cpu")


def test_training_stops_early_and_restores_the_best_validation_weights() -> None:
    from torch.utils.data import DataLoader

    from mbw.models.nrsfm import NRSfMPrior
    from mbw.prior import train_prior

    W, _ = nonrigid_scene(frames=40)
    torch.manual_seed(0)
    module = NRSfMPrior(W.shape[2], dims=(24, 12), bottleneck=4, lr=0.05)  # a large lr: the error jumps
    batch = {"W": torch.as_tensor(W), "weight": torch.ones(W.shape[:2]), "trusted": torch.ones(W.shape[:2], dtype=bool)}
    train = DataLoader([batch] * 5, batch_size=None)
    val = DataLoader([{"W": torch.as_tensor(W[:10])}], batch_size=None)
    cfg = PriorTrainingConfig(max_steps=10_000, steps_per_epoch=5, patience=3)
    history = train_prior(module, train, val, cfg, torch.device("cpu"))
    errors = [h["val_error"] for h in history]
    best = int(np.argmin(errors))
    assert len(history) == best + 1 + cfg.patience < 10_000 // 5  # stopped 3 validations after the best
    assert [h["step"] for h in history] == [5 * (i + 1) for i in range(len(history))]
    assert float(module.validation_step(next(iter(val)), 0)) == errors[best]  # the best weights are back
    assert not module.training


def test_training_stops_at_max_steps_without_validating_a_partial_epoch() -> None:
    from torch.utils.data import DataLoader

    from mbw.models.nrsfm import NRSfMPrior
    from mbw.prior import train_prior

    W, _ = nonrigid_scene(frames=20)
    module = NRSfMPrior(W.shape[2], dims=(24, 12), bottleneck=4)
    batch = {"W": torch.as_tensor(W), "weight": torch.ones(W.shape[:2]), "trusted": torch.ones(W.shape[:2], dtype=bool)}
    history = train_prior(module, DataLoader([batch] * 4, batch_size=None),
                          DataLoader([{"W": torch.as_tensor(W)}], batch_size=None),
                          PriorTrainingConfig(max_steps=10, steps_per_epoch=4, patience=100), torch.device("cpu"))
    assert [h["step"] for h in history] == [4, 8] and module.steps_done == 9
