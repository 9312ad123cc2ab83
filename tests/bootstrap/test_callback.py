"""BootstrapCallback state that must survive a checkpoint, and its per-batch reseeding."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from mbw.bootstrap import BootstrapCallback
from mbw.io.checkpoint import load_checkpoint


def test_best_weights_of_the_iteration_in_progress_travel_in_the_checkpoint(tmp_path) -> None:
    cb = BootstrapCallback(iterations=2, epochs_per_iteration=3)
    cb.completed = 1
    cb.history = [{"iteration": 0, "pck_auc": 0.1}, {"iteration": 1, "pck_auc": 0.7}]
    cb._best_val = 0.25
    cb._best_state = {"head.weight": torch.arange(6.0).view(2, 3), "head.bias": torch.tensor([1.5, -2.0])}
    path = tmp_path / "last.ckpt"
    torch.save({"callbacks": {"BootstrapCallback": cb.state_dict()}}, path)

    restored = BootstrapCallback(iterations=2, epochs_per_iteration=3)
    restored.load_state_dict(load_checkpoint(path)["callbacks"]["BootstrapCallback"])
    assert restored.completed == 1 and restored.history == cb.history
    assert restored._best_val == 0.25
    assert restored._best_state.keys() == cb._best_state.keys()
    for k, v in cb._best_state.items():
        assert torch.equal(restored._best_state[k], v)


def test_state_of_an_older_checkpoint_without_best_weights_loads() -> None:
    cb = BootstrapCallback()
    cb.load_state_dict({"completed": 0, "history": []})
    assert cb.completed == 0 and cb._best_state is None and cb._best_val == float("inf")


def test_random_draws_depend_only_on_epoch_and_batch() -> None:
    cb = BootstrapCallback()

    def draw(epoch: int, batch_idx: int, noise: int) -> torch.Tensor:
        torch.rand(noise)  # whatever ran before (data loading, a resume) must not matter
        cb.on_train_batch_start(SimpleNamespace(current_epoch=epoch), None, None, batch_idx)
        return torch.rand(4)

    assert torch.equal(draw(2, 5, 0), draw(2, 5, 17))
    assert not torch.equal(draw(2, 5, 0), draw(2, 6, 0))
    assert not torch.equal(draw(2, 5, 0), draw(3, 5, 0))


def test_the_end_of_run_table_names_its_columns_with_units() -> None:
    from mbw.bootstrap.outputs import summary_table

    table = summary_table([{"iteration": 0, "labeled_fraction": 0.5, "accepted_precision": 0.25,
                            "time/iteration": 12.0}, {"iteration": 1, "labeled_fraction": 0.9}])
    head, _, first, second = table.splitlines()[1:]
    assert head == "| iteration | labeled samples | accepted samples with every joint within 5% | time (s) |"
    assert first == "| 0 | 50.0% | 25.0% | 12 |" and second == "| 1 | 90.0% |  |  |"
