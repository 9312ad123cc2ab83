"""BootstrapCallback state that must survive a checkpoint, and its model selection."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from mbw.bootstrap import BootstrapCallback
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.filters import TomasiKanadeFilter
from mbw.io.checkpoint import load_checkpoint


def test_best_weights_of_the_iteration_in_progress_travel_in_the_checkpoint(tmp_path) -> None:
    cb = BootstrapCallback(iterations=2, epochs_per_iteration=3)
    cb.completed = 1
    cb.history = [{"iteration": 0, "pck_auc": 0.1}, {"iteration": 1, "pck_auc": 0.7}]
    cb._best.offer((0.25, 0.5), torch.nn.Linear(3, 2))
    path = tmp_path / "last.ckpt"
    torch.save({"callbacks": {"BootstrapCallback": cb.state_dict()}}, path)

    restored = BootstrapCallback(iterations=2, epochs_per_iteration=3)
    restored.load_state_dict(load_checkpoint(path)["callbacks"]["BootstrapCallback"])
    assert restored.completed == 1 and restored.history == cb.history
    assert restored._best.key == (0.25, 0.5)
    assert restored._best.state.keys() == cb._best.state.keys() == {"weight", "bias"}
    for k, v in cb._best.state.items():
        assert torch.equal(restored._best.state[k], v)


def test_state_of_an_older_checkpoint_without_best_weights_loads() -> None:
    cb = BootstrapCallback()
    cb.load_state_dict({"completed": 0, "history": []})
    assert cb.completed == 0 and cb._best.state is None and cb._best.key == (float("inf"), float("inf"))


def _validated(cb: BootstrapCallback, metrics: dict[str, float], weight: float) -> None:
    trainer = SimpleNamespace(sanity_checking=False, callback_metrics={k: torch.tensor(v) for k, v in metrics.items()})
    cb.on_validation_end(trainer, _module(weight))


def _module(weight: float) -> torch.nn.Module:
    m = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        m.weight.fill_(weight)
    return m


def test_model_selection_keeps_the_epoch_with_the_highest_val_pck_ties_to_the_lower_loss() -> None:
    cb = BootstrapCallback()
    assert (cb.monitor, cb.monitor_mode) == ("val/pck", "max")
    _validated(cb, {"val/pck": 0.6, "val/loss": 0.1}, 1.0)
    _validated(cb, {"val/pck": 0.9, "val/loss": 0.5}, 2.0)  # higher PCK wins despite the higher loss
    _validated(cb, {"val/pck": 0.8, "val/loss": 0.01}, 3.0)
    assert float(cb._best.state["weight"]) == 2.0
    _validated(cb, {"val/pck": 0.9, "val/loss": 0.4}, 4.0)  # a tie: the lower loss wins
    _validated(cb, {"val/pck": 0.9, "val/loss": 0.45}, 5.0)
    assert float(cb._best.state["weight"]) == 4.0

    by_loss = BootstrapCallback(monitor="val/loss", monitor_mode="min")
    _validated(by_loss, {"val/pck": 0.6, "val/loss": 0.1}, 1.0)
    _validated(by_loss, {"val/pck": 0.9, "val/loss": 0.5}, 2.0)
    assert float(by_loss._best.state["weight"]) == 1.0


def test_a_monitor_the_detector_does_not_log_is_one_clear_error() -> None:
    from mbw.errors import ConfigError

    cb = BootstrapCallback(monitor="val/pck_auc")
    with pytest.raises(ConfigError, match="val/pck_auc.*logs val/loss, val/pck"):
        _validated(cb, {"val/pck": 0.6, "val/loss": 0.1}, 1.0)


def test_the_end_of_run_table_names_its_columns_with_units() -> None:
    from mbw.bootstrap.outputs import summary_table

    table = summary_table([{"iteration": 0, "labeled_fraction": 0.5, "accepted_precision": 0.25,
                            "time/flow": 3.0, "time/iteration": 12.0},
                           {"iteration": 1, "labeled_fraction": 0.9, "time/detector_train": 61.4}])
    head, _, first, second = table.splitlines()[1:]
    assert head == ("| iteration | labeled samples | accepted samples with every joint within 5% | flow (s) | "
                    "detector training (s) | loop stages (s) |")
    assert first == "| 0 | 50.0% | 25.0% | 3 |  | 12 |" and second == "| 1 | 90.0% |  |  | 61 |  |"


# -- one detector iteration, on a real (tiny) DataModule with a stand-in detector ------------------
@pytest.fixture(scope="module")
def tiny_dm(tmp_path_factory):
    from mbw.datamodules import SyntheticDataModule

    dm = SyntheticDataModule(views=2, frames=24, width=96, height=72, label_fraction=0.15,
                             cache_dir=str(tmp_path_factory.mktemp("scenes")), codec=HeatmapCodec(32, 8),
                             batch_size=4)
    dm.setup("fit")
    return dm


def _trainer(root, device: str = "cpu"):
    return SimpleNamespace(default_root_dir=str(root), world_size=1, is_global_zero=True, loggers=[],
                           progress_bar_callback=None, strategy=SimpleNamespace(root_device=torch.device(device)))


def test_every_nested_trainer_runs_on_the_outer_trainers_device(tiny_dm, tmp_path, monkeypatch):
    """Flow (iteration 0) and the prior (iterations 0 and 1) get the loop's accelerator and device:
    the outer trainer here pretends to run on the second GPU; spies record what flow's nested
    Trainer and the prior's training loop are asked for, then run them on the CPU."""
    import lightning
    import numpy as np

    import mbw.prior.filter
    from mbw.bootstrap import callback as cb_module
    from mbw.prior import PriorConfig, PriorTrainingConfig, ShapePriorFilter
    from mbw.tracking import FlowConfig

    real, asked = lightning.Trainer, []

    def spy(*args, **kwargs):
        asked.append((kwargs.get("accelerator"), kwargs.get("devices")))
        return real(*args, **{**kwargs, "accelerator": "cpu", "devices": 1})

    def prior_device(accelerator, devices):
        asked.append((accelerator, devices))
        return torch.device("cpu")

    monkeypatch.setattr(lightning, "Trainer", spy)
    monkeypatch.setattr(mbw.prior.filter, "training_device", prior_device)
    monkeypatch.setattr(tiny_dm, "labels", tiny_dm.labels)  # the loop replaces them: restored afterwards
    gt = tiny_dm.ground_truth.W.astype(np.float32)
    monkeypatch.setattr(cb_module, "predict_detector",
                        lambda *a, **k: (gt, np.full(gt.shape[:3], 0.9, np.float32)))
    prior = PriorConfig(training=PriorTrainingConfig(max_steps=20, steps_per_epoch=10, batch_size=16))
    # FlowConfig's own (lenient) flow: the tiny scene gives the loop's strict flow too few tracks
    loop = BootstrapCallback(iterations=1, epochs_per_iteration=1, filter=ShapePriorFilter(prior), flow=FlowConfig(),
                             report=False)
    outer = _trainer(tmp_path, "cuda:1")
    loop._iteration_zero(outer, tiny_dm)
    loop._detector_iteration(outer, torch.nn.Linear(1, 1), tiny_dm, 1)
    # flow, then each restart of the prior of iterations 0 and 1
    assert asked == [("cuda", [1])] * (1 + 2 * prior.training.restarts), asked
    # on the CPU (what mbw fit runs here): the CPU, one device
    assert BootstrapCallback.nested_device(real(accelerator="cpu", devices=1, logger=False)) == \
        {"accelerator": "cpu", "devices": 1}


def test_a_detector_iteration_scores_detections_and_rebuilds_the_labeled_set(tiny_dm, tmp_path, monkeypatch):
    """Detections that agree across views are accepted, gross errors rejected, manual labels kept
    bit for bit; the iteration is saved and handed to the DataModule."""
    import numpy as np

    from mbw.bootstrap import callback as cb_module
    from mbw.labels import LabelSet, Source

    dm = tiny_dm
    gt = dm.ground_truth.W.astype(np.float32)
    W_det = gt.copy()
    bad = np.zeros(gt.shape[:2], bool)
    bad[5:9, 1] = True  # a gross error on one joint of some samples of view 2
    W_det[bad, 3] += 30.0
    seen = {}

    def fake_predict(model, dm_, box, batch_size, progress=True):
        seen["box"] = box.copy()
        return W_det, np.full(W_det.shape[:3], 0.9, np.float32)

    monkeypatch.setattr(cb_module, "predict_detector", fake_predict)
    prev = dm.labels
    loop = BootstrapCallback(iterations=2, epochs_per_iteration=1, filter=TomasiKanadeFilter(), report=False)
    model = torch.nn.Linear(1, 1).train()
    loop._detector_iteration(_trainer(tmp_path), model, dm, 1)

    assert np.array_equal(seen["box"], prev.box, equal_nan=True)  # crops where the previous labels were
    assert model.training, "the detector's mode is restored"
    new = dm.labels
    assert new is not prev and loop.completed == 1 and loop.history[-1]["iteration"] == 1
    m = dm.manual
    assert new.accepted[m].all() and np.array_equal(new.W[m], dm.W_manual[m])
    assert (new.source[m] == Source.MANUAL).all()
    # the labeled set holds the filter's decisions and its denoised joints (the same filter, refit)
    from mbw.bootstrap.stages import fit_filter

    W_train = np.where(m[..., None, None], dm.W_manual, W_det)
    res = fit_filter(loop.filter, W_train, m).score(W_det)
    assert np.array_equal(new.accepted[~m], res.accept[~m])
    acc = new.accepted & ~m
    np.testing.assert_allclose(new.W[acc], res.W_hat[acc])
    assert new.accepted[~m & ~bad].mean() > 0.8 and new.accepted[bad].mean() < 0.8
    assert (new.source[new.accepted & ~m] == Source.DETECTOR).all()
    saved = LabelSet.load(tmp_path / "iterations" / "iter_01" / "labels.npz")
    assert np.array_equal(saved.W, new.W, equal_nan=True) and np.array_equal(saved.accepted, new.accepted)
    # what it chose from is kept for analysis: the detections with their heatmap confidence
    with np.load(tmp_path / "iterations" / "iter_01" / "candidates.npz") as cands:
        assert np.array_equal(cands["W"], W_det, equal_nan=True) and (cands["peak"] == 0.9).all()
        assert cands["residual"].shape == W_det.shape[:3] and float(cands["threshold"]) > 0


def test_only_the_last_iterations_labels_trust_by_likelihood(tiny_dm, tmp_path, monkeypatch):
    """The labels users get trust a joint when its likelihood reaches ``select.trust_likelihood``;
    an earlier iteration keeps the prior's decisions, which the next detector trains on."""
    import numpy as np

    from mbw.bootstrap import callback as cb_module

    dm = tiny_dm
    W_det = dm.ground_truth.W.astype(np.float32)
    peak = np.full(W_det.shape[:3], 0.9, np.float32)
    peak[..., 0] = 0.02  # one joint the heatmap barely saw: accepted by the prior, unlikely
    monkeypatch.setattr(cb_module, "predict_detector", lambda *a, **k: (W_det, peak))
    m, prev = dm.manual, dm.labels
    for iterations, final in ((2, False), (1, True)):
        loop = BootstrapCallback(iterations=iterations, epochs_per_iteration=1, filter=TomasiKanadeFilter(),
                                 report=False)
        loop._detector_iteration(_trainer(tmp_path / str(iterations)), torch.nn.Linear(1, 1), dm, 1)
        new = dm.labels
        judged = (new.accepted & ~m)[..., None] & new.mask
        unlikely = judged & (new.likelihood < 0.7)
        assert unlikely[..., 0].any() and not unlikely[..., 1:].all()
        if final:
            assert np.array_equal(new.trusted[judged], (new.likelihood >= 0.7)[judged])
        else:
            assert new.trusted[unlikely].any()
        assert new.trusted[m & new.mask.any(-1)].any() and new.trusted[m[..., None] & new.mask].all()
    dm.set_labels(prev)  # the module's DataModule as the other tests found it


def test_time_per_stage_reaches_metrics_json_the_end_of_run_table_and_tensorboard(tiny_dm, tmp_path, monkeypatch):
    """The detector's training time (first epoch's start to the iteration's last epoch's end) joins
    the loop's own stages in metrics.json, in the table printed at the end and in TensorBoard."""
    import json
    import time

    import numpy as np
    from lightning.pytorch.loggers import TensorBoardLogger
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from mbw.bootstrap import callback as cb_module
    from mbw.bootstrap.outputs import summary_table

    gt = tiny_dm.ground_truth.W.astype(np.float32)
    monkeypatch.setattr(cb_module, "predict_detector",
                        lambda *a, **k: (gt, np.full(gt.shape[:3], 0.9, np.float32)))
    monkeypatch.setattr(tiny_dm, "labels", tiny_dm.labels)  # the loop replaces them: restored afterwards
    loop = BootstrapCallback(iterations=2, epochs_per_iteration=2, filter=TomasiKanadeFilter(), report=False)
    logger = TensorBoardLogger(str(tmp_path / "tb"), name="", version="")
    outer = _trainer(tmp_path)
    outer.loggers = [logger]
    model = torch.nn.Linear(1, 1)
    for epoch in (2, 3):  # iteration 2's two epochs; the timer starts at the iteration's first
        outer.current_epoch = epoch
        loop.on_train_epoch_start(outer, model)
        if epoch == 2:
            started = loop._train_started
            time.sleep(0.2)
    loop._detector_iteration(outer, model, tiny_dm, 2)
    logger.experiment.flush()

    metrics = json.loads((tmp_path / "iterations" / "iter_02" / "metrics.json").read_text())
    assert metrics["time/detector_train"] >= 0.2 and loop._train_started is None and started is not None
    assert {"time/detector_predict", "time/prior", "time/iteration"} <= metrics.keys()
    head, _, row = summary_table(loop.history).splitlines()[1:]
    cells = dict(zip(head.strip("| ").split(" | "), row.strip("| ").split(" | "), strict=True))
    assert cells["detector training (s)"] == f"{metrics['time/detector_train']:.0f}"
    assert {"detector predictions (s)", "prior (s)", "loop stages (s)"} <= cells.keys()
    events = EventAccumulator(str(tmp_path / "tb")).Reload()
    tags = set(events.Tags()["scalars"])
    assert {"bootstrap/time/detector_train", "bootstrap/time/detector_predict", "bootstrap/time/prior",
            "bootstrap/time/iteration"} <= tags
    (point,) = events.Scalars("bootstrap/time/detector_train")
    assert point.step == 2 and point.value == pytest.approx(metrics["time/detector_train"], rel=1e-5)


def test_set_labels_changes_what_the_next_training_loader_yields(tiny_dm):
    import numpy as np

    from mbw.labels import JointState

    dm = tiny_dm
    old = dm.labels
    first = dm.train_dataloader().dataset
    grown = old.copy()
    grown.accepted[:] = True
    grown.W = np.where(grown.manual[..., None, None], grown.W, dm.ground_truth.W.astype(np.float32) + 1.0)
    grown.joint_state[:] = np.where(grown.mask, JointState.ACCEPTED, JointState.NONE)  # every joint trained on
    try:
        dm.set_labels(grown)
        second = dm.train_dataloader().dataset
    finally:
        dm.set_labels(old)
    assert len(second.samples) > len(first.samples)
    assert {tuple(s) for s in second.samples} == {tuple(s) for s in dm.labeled_samples("train")} | {
        tuple(s) for s in second.samples}
    n, v = next(s for s in second.samples[::-1] if not grown.manual[s[0], s[1]])  # a pseudo-label: it changed
    assert np.array_equal(second.W[n, v], grown.W[n, v]) and not np.array_equal(first.W[n, v], second.W[n, v])
