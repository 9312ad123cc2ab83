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
    from mbw.prior import PriorTraining

    W, _ = nonrigid_scene(frames=40)
    torch.manual_seed(0)
    module = NRSfMPrior(W.shape[2], PriorModelConfig(dims=(24, 12), bottleneck=4),
                        PriorTrainingConfig(lr=0.05))  # a large lr: the error jumps
    batch = {"W": torch.as_tensor(W), "weight": torch.ones(W.shape[:2]), "trusted": torch.ones(W.shape[:2], dtype=bool)}
    train = DataLoader([batch] * 5, batch_size=None)
    val = DataLoader([{"W": torch.as_tensor(W[:10])}], batch_size=None)
    cfg = PriorTrainingConfig(max_steps=10_000, steps_per_epoch=5, patience=3)
    history = PriorTraining(module, train, val, cfg, torch.device("cpu")).run().finish()
    errors = [h["val_error"] for h in history]
    best = int(np.argmin(errors))
    assert len(history) == best + 1 + cfg.patience < 10_000 // 5  # stopped 3 validations after the best
    assert [h["step"] for h in history] == [5 * (i + 1) for i in range(len(history))]
    assert float(module.validation_step(next(iter(val)), 0)) == errors[best]  # the best weights are back
    assert not module.training


def test_training_stops_at_max_steps_without_validating_a_partial_epoch(nonrigid_scene) -> None:
    from torch.utils.data import DataLoader

    from mbw.models.nrsfm import NRSfMPrior
    from mbw.prior import PriorTraining

    W, _ = nonrigid_scene(frames=20)
    module = NRSfMPrior(W.shape[2], PriorModelConfig(dims=(24, 12), bottleneck=4))
    batch = {"W": torch.as_tensor(W), "weight": torch.ones(W.shape[:2]), "trusted": torch.ones(W.shape[:2], dtype=bool)}
    history = PriorTraining(module, DataLoader([batch] * 4, batch_size=None),
                            DataLoader([{"W": torch.as_tensor(W)}], batch_size=None),
                            PriorTrainingConfig(max_steps=10, steps_per_epoch=4, patience=100),
                            torch.device("cpu")).run().finish()
    assert [h["step"] for h in history] == [4, 8] and module.steps_done == 9


def test_a_training_stopped_and_resumed_is_the_same_run_bit_for_bit(nonrigid_scene) -> None:
    """Stopped after a validation (random draws of another training in between) and resumed: the
    same history and weights as one uninterrupted run."""
    from mbw.models.nrsfm import NRSfMPrior
    from mbw.prior import PriorTraining
    from mbw.prior.data import split_frames, training_loaders

    torch.set_num_threads(1)
    W, _ = nonrigid_scene(frames=40)
    trusted = np.zeros(W.shape[:2], bool)
    trusted[::4] = True
    cfg = PriorTrainingConfig(max_steps=60, steps_per_epoch=8, batch_size=16, patience=100)
    model = PriorModelConfig(dims=(24, 12), bottleneck=4)

    def start() -> tuple[NRSfMPrior, tuple]:
        train_f, val_f = split_frames(trusted, cfg, 0)
        loaders = training_loaders(W, trusted, train_f, val_f, cfg, 3)
        torch.manual_seed(3)
        return NRSfMPrior(W.shape[2], model, cfg), loaders

    alone, loaders = start()
    whole = PriorTraining(alone, *loaders, cfg, torch.device("cpu")).run().finish()
    resumed, loaders = start()
    run = PriorTraining(resumed, *loaders, cfg, torch.device("cpu")).run(until=20)
    assert run.step == 24 and not run.done and len(run.history) == 3  # the first validation at or after step 20
    assert run.best_error == min(h["val_error"] for h in run.history)
    torch.manual_seed(99)
    torch.rand(1000)  # another training's draws
    parts = run.run().finish()
    assert parts == whole and run.done and run.step == 60
    for (name, a), b in zip(alone.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
