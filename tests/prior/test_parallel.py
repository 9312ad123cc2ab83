"""Tests for mbw.prior.parallel: restarts trained side by side give the results of one after the
other, bit for bit; a child that fails is trained again in the parent; Ctrl-C stops the children."""

from __future__ import annotations

import multiprocessing
import os
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from mbw.prior import ShapePriorFilter
from mbw.prior import filter as prior_filter
from mbw.prior.parallel import map_forked, spare_workers

two_cores = pytest.mark.skipif(spare_workers(1) < 1, reason="needs two cores and fork (Linux)")


def _fit(W: np.ndarray, trusted: np.ndarray, config, parallel: bool) -> ShapePriorFilter:
    cfg = replace(config, training=replace(config.training, restarts=2, max_steps=100),
                  runtime=replace(config.runtime, parallel_restarts=parallel, num_threads=1))
    return ShapePriorFilter(cfg).fit(W, trusted)


def _same(a: ShapePriorFilter, b: ShapePriorFilter, W: np.ndarray) -> None:
    assert a.restart == b.restart and a.restart_errors == b.restart_errors and a.val_error == b.val_error
    assert a.restart_histories == b.restart_histories and a.restart_steps_done == b.restart_steps_done
    assert a.threshold == b.threshold and np.array_equal(a.val_scores, b.val_scores)
    np.testing.assert_array_equal(a.joint_scale, b.joint_scale)
    sa, sb = a.module.state_dict(), b.module.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    ra, rb = a.score(W), b.score(W)
    assert np.array_equal(ra.score, rb.score, equal_nan=True) and np.array_equal(ra.accept, rb.accept)


@pytest.fixture(scope="module")
def scene(nonrigid_scene):
    W, _ = nonrigid_scene(frames=60)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::5] = True
    return W, trusted


@two_cores
def test_restarts_side_by_side_give_the_same_prior(scene, prior_config, monkeypatch) -> None:
    W, trusted = scene
    calls: list[int] = []
    real = prior_filter.map_forked
    monkeypatch.setattr(prior_filter, "map_forked", lambda *a, **k: calls.append(1) or real(*a, **k))
    side_by_side = _fit(W, trusted, prior_config, parallel=True)
    assert calls == [1]  # restart 1 did train in a child process
    one_after_the_other = _fit(W, trusted, prior_config, parallel=False)
    assert calls == [1]
    _same(side_by_side, one_after_the_other, W)


def _fails(*args):
    raise RuntimeError("no memory")


@two_cores
def test_a_restart_whose_child_fails_is_trained_here(scene, prior_config, monkeypatch) -> None:
    W, trusted = scene
    monkeypatch.setattr(prior_filter, "_train_restart", _fails)
    _same(_fit(W, trusted, prior_config, parallel=True), _fit(W, trusted, prior_config, parallel=False), W)


def _sleep(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def _die() -> None:
    os._exit(3)


def _interrupted() -> None:
    raise KeyboardInterrupt


def test_map_forked_results_and_failures() -> None:
    if spare_workers(1) < 1:
        pytest.skip("needs two cores and fork (Linux)")
    mine, theirs = map_forked(_sleep, [(0.1,), (0.2,), (0.0,)], 2, 1, lambda: "here")
    assert (mine, theirs) == ("here", [0.1, 0.2, 0.0])
    assert map_forked(lambda: _die(), [()], 1, 1, lambda: 1) == (1, [None])  # a child that dies: None


def test_a_child_that_hangs_is_stopped(monkeypatch) -> None:
    if spare_workers(1) < 1:
        pytest.skip("needs two cores and fork (Linux)")
    import mbw.prior.parallel as parallel

    monkeypatch.setattr(parallel, "WAIT_GRACE", 1.0)
    t0 = time.perf_counter()
    assert map_forked(_sleep, [(60.0,)], 1, 1, lambda: "here") == ("here", [None])
    assert time.perf_counter() - t0 < 20 and not multiprocessing.active_children()


def test_no_forks_off_the_main_thread() -> None:
    """A prior trained in a thread (the labeling server's) keeps its restarts in turn."""
    import threading

    seen: list[int] = []
    t = threading.Thread(target=lambda: seen.append(spare_workers(1)))
    t.start()
    t.join()
    assert seen == [0]


def test_an_interrupt_here_stops_the_children() -> None:
    if spare_workers(1) < 1:
        pytest.skip("needs two cores and fork (Linux)")
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        map_forked(_sleep, [(60.0,)], 1, 1, _interrupted)
    assert time.perf_counter() - t0 < 20 and not multiprocessing.active_children()


def test_off_linux_no_workers(monkeypatch) -> None:
    import mbw.prior.parallel as parallel

    monkeypatch.setattr(parallel.sys, "platform", "darwin")
    assert spare_workers(1) == 0
