"""Tests of the shape prior's training loop (:mod:`mbw.prior.training`): its device, early stopping
with the best weights restored, and the step limit."""

from __future__ import annotations

import numpy as np
import torch

from mbw.prior import PriorModelConfig, PriorTrainingConfig


def test_the_device_follows_the_accelerator_and_devices() -> None:
    from mbw.prior import training_device

    assert training_device("cpu", 1) == torch.device("cpu")
    assert training_device("gpu", [1]) == torch.device("cuda", 1)  # a DDP rank's own device
    assert training_device("cuda", 1) == torch.device("cuda", 0)
    assert training_device("auto", 1).type == ("cuda" if torch.cuda.is_available() else
                                               "mps" if torch.backends.mps.is_available() else "cpu")


def test_training_stops_early_and_restores_the_best_validation_weights(nonrigid_scene) -> None:
    from torch.utils.data import DataLoader

    from mbw.models.nrsfm import NRSfMPrior
    from mbw.prior import train_prior

    W, _ = nonrigid_scene(frames=40)
    torch.manual_seed(0)
    module = NRSfMPrior(W.shape[2], PriorModelConfig(dims=(24, 12), bottleneck=4),
                        PriorTrainingConfig(lr=0.05))  # a large lr: the error jumps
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


def test_training_stops_at_max_steps_without_validating_a_partial_epoch(nonrigid_scene) -> None:
    from torch.utils.data import DataLoader

    from mbw.models.nrsfm import NRSfMPrior
    from mbw.prior import train_prior

    W, _ = nonrigid_scene(frames=20)
    module = NRSfMPrior(W.shape[2], PriorModelConfig(dims=(24, 12), bottleneck=4))
    batch = {"W": torch.as_tensor(W), "weight": torch.ones(W.shape[:2]), "trusted": torch.ones(W.shape[:2], dtype=bool)}
    history = train_prior(module, DataLoader([batch] * 4, batch_size=None),
                          DataLoader([{"W": torch.as_tensor(W)}], batch_size=None),
                          PriorTrainingConfig(max_steps=10, steps_per_epoch=4, patience=100), torch.device("cpu"))
    assert [h["step"] for h in history] == [4, 8] and module.steps_done == 9
