"""Multi-view suggestions and click checks with a real shape prior trained on the synthetic
scene's 2D (frames 0, 2, 4, ...; the checks use odd frames it never saw)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbw.label.priors import PriorService, default_prior_config, trusted_samples
from mbw.label.suggest import check_clicks, known_views, leave_one_out, propose
from mbw.prior import PriorConfig, PriorModelConfig, PriorTrainingConfig


@pytest.fixture(scope="module")
def prior(scene):
    torch.set_num_threads(1)
    sc, _ = scene
    W = np.full_like(sc.W, np.nan)
    W[::2] = sc.W[::2]
    cfg = PriorConfig(seed=0, model=PriorModelConfig(dims=(48, 24)),
                      training=PriorTrainingConfig(candidate_weight=0.0, max_steps=400, steps_per_epoch=20,
                                                   patience=100, batch_size=16))
    svc = PriorService(min_frames=4, config=cfg)
    assert svc.update(W)
    svc.wait(120)
    assert svc.state == "ready", svc.message
    return svc, sc


def diag(p: np.ndarray) -> float:
    return float(np.linalg.norm(p.max(0) - p.min(0)))


def test_known_views_and_leave_one_out() -> None:
    W = np.full((2, 5, 2), np.nan)
    W[0, :4] = 1.0
    W[1, :2] = 2.0
    assert known_views(W).tolist() == [True, False]
    batch, which = leave_one_out(W)
    assert len(batch) == 0  # a single known view: nothing to contradict it
    W[1, :3] = 2.0
    batch, which = leave_one_out(W)
    assert which == [(0, 0), (0, 1), (0, 2), (0, 3)]  # view 1 would lose its camera without any click
    assert all(np.isnan(b[v, j]).all() for b, (v, j) in zip(batch, which, strict=True))


def test_proposals_from_the_other_views(prior) -> None:
    svc, sc = prior
    errs = []
    for i in (1, 9, 21, 33):
        truth = sc.W[i]
        W = np.full_like(truth, np.nan)
        W[0] = truth[0]  # every joint in view 1
        W[1, [0, 3, 4, 5, 8]] = truth[1, [0, 3, 4, 5, 8]]  # five clicks in view 2
        prop = propose(svc.predictor(), W)
        assert prop.source == ["prior", "prior"]
        missing = np.isnan(W[1]).any(-1)
        assert np.isfinite(prop.W[1, missing]).all() and np.isnan(prop.W[1, ~missing]).all()
        assert np.isnan(prop.W[0]).all()  # nothing left to propose there
        errs.append(np.linalg.norm(prop.W[1, missing] - truth[1, missing], axis=-1).mean() / diag(truth[1]))
    assert np.mean(errs) < 0.1, errs


def test_unknown_camera_gets_the_fallback(prior) -> None:
    svc, sc = prior
    W = np.full_like(sc.W[5], np.nan)
    W[0] = sc.W[5, 0]
    W[1, :2] = sc.W[5, 1, :2]  # two clicks: this view's camera is not known yet
    fallback = sc.W[5] + 1.0
    prop = propose(svc.predictor(), W, fallback=fallback)
    assert prop.source == ["prior", "run"]
    np.testing.assert_allclose(prop.W[1, 2:], fallback[1, 2:])
    assert propose(None, W).source == [None, None]


def test_left_right_swap_is_flagged(prior) -> None:
    """A swap is detectable when the twins lie further apart than the prior's error: the test
    swaps, in unseen frames where some pair is that far apart, the pair furthest apart in view 2."""
    svc, sc = prior
    names = list(sc.skeleton.names)
    pairs = sc.skeleton.pairs
    thr = 2 * svc.threshold
    def gap(i: int, ab: tuple[int, int]) -> float:
        return float(np.linalg.norm(sc.W[i, 1, ab[0]] - sc.W[i, 1, ab[1]]))

    apart = {i: max(pairs, key=lambda ab: gap(i, ab)) for i in range(1, 40, 2)}
    far = [i for i, (a, b) in apart.items()
           if np.linalg.norm(sc.W[i, 1, a] - sc.W[i, 1, b]) > 1.5 * thr * diag(sc.W[i, 1])][:3]
    assert len(far) == 3
    hits = clean = 0
    for i in far:
        W = sc.W[i].copy()
        clean += len(check_clicks(svc.predictor(), W, thr, pairs))
        a, b = apart[i]
        W[1, [a, b]] = W[1, [b, a]]
        flags = [f for f in check_clicks(svc.predictor(), W, thr, pairs) if f.view == 1 and f.joint in (a, b)]
        hits += bool(flags) and all(f.swap in (a, b) for f in flags)
        assert all("swapped" in f.message(names) for f in flags)
    assert hits == 3 and clean <= 1


def test_prior_service_waits_for_enough_frames() -> None:
    svc = PriorService(min_frames=4)
    W = np.full((10, 2, 5, 2), np.nan)
    W[:3] = 1.0
    assert trusted_samples(W).sum() == 6
    assert not svc.update(W) and svc.state == "none"


def test_the_labeling_prior_forks_no_processes() -> None:
    """It trains in a thread of the labeling server: its restarts one after the other."""
    cfg = default_prior_config()
    assert cfg.training.restarts > 1 and not cfg.runtime.parallel_restarts
