"""Tests of the outlier-filter interface, the threshold rule and the baseline filters."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.filters import (
    FilterResult,
    LowRankFilter,
    MultiViewPCAFilter,
    ThresholdRule,
    TomasiKanadeFilter,
    TriangulationFilter,
    calibrate_threshold,
    residual_fraction,
    sample_scores,
)


def scene(frames: int = 60, views: int = 3, joints: int = 16, seed: int = 0):
    """Non-rigid shapes seen by static perspective cameras far away: W, S, proj (V, 3, 4)."""
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(joints, 3))
    basis = rng.normal(size=(2, joints, 3)) * 0.3
    coef = rng.normal(size=(frames, 2))
    S = base + np.einsum("nk,kpd->npd", coef, basis)
    projs, Ws = [], []
    for _ in range(views):
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        R *= np.sign(np.linalg.det(R))
        t = np.array([0.0, 0.0, 30.0])
        K = np.array([[3000.0, 0, 320], [0, 3000.0, 240], [0, 0, 1]])
        P = K @ np.c_[R, t]
        x = np.c_[S.reshape(-1, 3), np.ones(frames * joints)] @ P.T
        Ws.append((x[:, :2] / x[:, 2:]).reshape(frames, joints, 2))
        projs.append(P)
    W = np.stack(Ws, 1) + rng.normal(size=(frames, views, joints, 2)) * 0.3
    return W.astype(np.float32), S, np.stack(projs)


def test_threshold_rules() -> None:
    s = np.array([0.01, 0.02, 0.02, 0.03, np.nan])
    assert calibrate_threshold(
        s, ThresholdRule(mode="quantile", q=1.0, factor=2.0, floor=0.0)
    ) == pytest.approx(0.06)
    assert calibrate_threshold(s, ThresholdRule(floor=0.5)) == 0.5
    mad = calibrate_threshold(s, ThresholdRule(mode="mad", k=3.0, floor=0.0))
    assert mad == pytest.approx(0.02 + 3 * 1.4826 * 0.005)
    assert calibrate_threshold(s, ThresholdRule(mode="fixed", value=0.07)) == 0.07
    assert calibrate_threshold(np.array([np.nan]), ThresholdRule(floor=0.04)) == 0.04
    with pytest.raises(ValueError):
        calibrate_threshold(s, ThresholdRule(mode="fixed"))
    with pytest.raises(ValueError):
        calibrate_threshold(s, ThresholdRule(mode="minmax"))


def test_residual_and_scores() -> None:
    W = np.array([[[[0.0, 0.0], [10.0, 0.0], [0.0, np.nan]]]], np.float32)  # (1, 1, 3, 2)
    W_hat = np.array([[[[0.0, 0.0], [10.0, 1.0], [5.0, 5.0]]]], np.float32)
    r = residual_fraction(W, W_hat)
    assert r.shape == (1, 1, 3) and np.isnan(r[0, 0, 2])
    assert r[0, 0, 1] == pytest.approx(1.0 / np.hypot(10, 5))
    assert sample_scores(r, "max")[0, 0] == pytest.approx(r[0, 0, 1])
    assert sample_scores(r, "mean")[0, 0] == pytest.approx(r[0, 0, 1] / 2)
    assert np.isnan(sample_scores(np.full((1, 1, 3), np.nan), "q90")[0, 0])
    with pytest.raises(ValueError):
        sample_scores(r, "median")


@pytest.mark.parametrize("name", ["tri", "tk", "mvpca", "lowrank"])
def test_baseline_ranks_gross_outlier_first(name: str) -> None:
    W, _, proj = scene()
    trusted = np.zeros(W.shape[:2], bool)
    trusted[:10] = True
    flt = {
        "tri": TriangulationFilter(proj),
        "tk": TomasiKanadeFilter(),
        "mvpca": MultiViewPCAFilter(rank=3),
        "lowrank": LowRankFilter(rank=9),
    }[name]
    bad = W.copy()
    rng = np.random.default_rng(1)
    frames = np.arange(20, 60, 4)
    diag = np.linalg.norm(W.max(2) - W.min(2), axis=-1)
    for f in frames:
        bad[f, 1, 2] += 0.3 * diag[f, 1] * rng.normal(size=2) / np.sqrt(2) + 0.2 * diag[f, 1]
    bad[5, 0, 7] = np.nan
    res = flt.fit(bad, trusted).score(bad)
    assert isinstance(res, FilterResult)
    assert res.W_hat.shape == W.shape and res.residual.shape == W.shape[:3]
    assert res.score.shape == W.shape[:2] and res.accept.dtype == bool
    assert np.isnan(res.residual[5, 0, 7])
    clean = np.ones(W.shape[:2], bool)  # samples of frames without any corruption
    clean[frames] = False
    clean[:10] = False
    # a displacement can fall partly inside a model's subspace: most, not all, must stand out
    assert np.mean(res.score[frames, 1] > np.nanmax(res.score[clean])) >= 0.8
    assert np.median(res.score[frames, 1]) > 3 * np.nanmedian(res.score[clean])
    np.testing.assert_array_equal(res.accept, res.score <= res.threshold)


def test_check_reduce_accepts_max_mean_and_quantiles_only():
    from mbw.errors import ConfigError
    from mbw.filters import check_reduce

    for ok in ("max", "mean", "q90", "q0", "q100", "q99.5"):
        assert check_reduce(ok) == ok
    for bad in ("median", "q", "q101", "qx", "Max", ""):
        with pytest.raises(ConfigError, match="unknown score reduction"):
            check_reduce(bad)


def test_for_run_gives_a_fresh_copy_with_the_runs_cameras_and_leaves_the_template_alone():
    """The loop refits ``bootstrap.filter`` every iteration from a copy (``for_run``): a fitted copy
    does not change the template; triangulation takes its cameras from the run (``FitContext``)
    and refuses a run without them."""
    from mbw.errors import ConfigError
    from mbw.filters import FitContext, OutlierFilter, PassThroughFilter

    W, _, proj = scene()
    trusted = np.zeros(W.shape[:2], bool)
    trusted[:10] = True
    template = MultiViewPCAFilter(rank=3, threshold=ThresholdRule(mode="fixed", value=0.07), reduce="mean")
    fitted = template.for_run(FitContext()).fit(W, trusted)
    assert fitted is not template and template.basis is None and fitted.basis is not None
    assert fitted.threshold == 0.07 and fitted.reduce == "mean"  # its own settings, nobody else's
    tri = TriangulationFilter().for_run(FitContext(proj=proj)).fit(W, trusted)
    np.testing.assert_array_equal(tri.proj, proj)
    with pytest.raises(ConfigError, match="needs known cameras"):
        TriangulationFilter().for_run(FitContext())
    for flt in (template, tri, LowRankFilter(), TomasiKanadeFilter(), PassThroughFilter()):
        assert isinstance(flt, OutlierFilter) and flt.frames_needed() == 0 and list(flt.history) == []
    with pytest.raises(ConfigError, match="unknown score reduction"):
        LowRankFilter(reduce="median")
