"""Tests of :class:`mbw.best_weights.BestWeights`: only a strictly lower key replaces the kept weights,
which are a detached copy, and restoring puts them back."""

from __future__ import annotations

import torch

from mbw.best_weights import BestWeights


def test_keeps_the_lowest_key_and_restores_a_copy() -> None:
    net = torch.nn.Linear(2, 1)
    best = BestWeights()
    assert not best.restore(net)  # nothing kept yet: untouched
    assert best.offer(0.5, net)
    kept = net.weight.detach().clone()
    with torch.no_grad():
        net.weight.add_(1.0)  # the copy does not follow the module
    assert not best.offer(0.5, net) and not best.offer(float("nan"), net) and not best.offer(0.7, net)
    assert best.key == 0.5 and torch.equal(best.state["weight"], kept)
    assert best.restore(net) and torch.equal(net.weight, kept)


def test_tuple_keys_break_ties() -> None:
    net = torch.nn.Linear(2, 1)
    best = BestWeights(worst=(float("inf"), float("inf")))
    assert best.offer((-0.9, 0.3), net) and best.offer((-0.9, 0.2), net) and not best.offer((-0.8, 0.0), net)
    assert best.key == (-0.9, 0.2)
