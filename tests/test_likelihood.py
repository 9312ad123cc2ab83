"""The per-joint likelihood model: it is a probability, follows its evidence, and a fit recovers
the model that generated the truth; calibration error is measured honestly."""

from __future__ import annotations

import numpy as np

from mbw.likelihood import LikelihoodModel, calibration, fit_likelihood


def test_a_fit_recovers_the_generating_model_and_is_calibrated():
    rng = np.random.default_rng(0)
    truth = LikelihoodModel(bias=-1.0, residual=-1.5, peak=5.0, flow_bias=0.5, flow_residual=-2.0)
    m = 20_000
    ratio = np.exp(rng.normal(-0.5, 1.0, m))
    conf = np.where(rng.random(m) < 0.5, rng.random(m), np.nan)  # half are flow joints: no heatmap
    right = rng.random(m) < truth(ratio, conf)
    fit = fit_likelihood(ratio, conf, right)
    for name in ("bias", "residual", "peak", "flow_bias", "flow_residual"):
        assert abs(getattr(fit, name) - getattr(truth, name)) < 0.2, name
    ece, table = calibration(fit(ratio, conf), right)
    assert ece < 0.02 and table[:, 2].sum() == m
    # a constant answer is badly calibrated where the truth varies
    assert calibration(np.full(m, 0.99), right)[0] > 0.2


def test_the_likelihood_falls_with_the_residual_rises_with_the_heatmap_and_is_nan_where_unknown():
    model = LikelihoodModel()
    p = model(np.array([0.1, 1.0, 10.0]), np.array([0.9, 0.9, 0.9]))
    assert p[0] > p[1] > p[2] and ((p > 0) & (p < 1)).all()
    assert model(np.array([1.0]), np.array([0.9]))[0] > model(np.array([1.0]), np.array([0.1]))[0]
    flow = model(np.array([0.5, 0.5]), np.array([np.nan, 0.5]))
    assert flow[0] == model(np.array([0.5]))[0]  # no heatmap: the flow part
    assert np.isfinite(model(np.array([0.0]))).all()  # a zero residual is not log(0)


def test_a_part_is_fitted_only_on_enough_joints_some_right_and_some_wrong():
    from mbw.likelihood import MIN_FIT_JOINTS, fitted_parts

    m = MIN_FIT_JOINTS
    ratio, right = np.ones(2 * m), np.arange(2 * m) % 2 == 0
    det_and_flow = np.where(np.arange(2 * m) < m, 0.5, np.nan)
    assert fitted_parts(ratio, det_and_flow, right) == (True, True)
    assert fitted_parts(ratio[1:], det_and_flow[1:], right[1:]) == (False, True)  # m - 1 detections
    assert fitted_parts(ratio, det_and_flow, np.ones(2 * m, bool)) == (False, False)  # all right
    fit = fit_likelihood(ratio[1:], det_and_flow[1:], right[1:])
    assert (fit.bias, fit.residual, fit.peak) == (LikelihoodModel().bias, LikelihoodModel().residual,
                                                  LikelihoodModel().peak)
