"""The keypoint detector: it overfits a few crops, trains under Lightning with a held-out
validation split, checkpoints carry the skeleton, and bad checkpoints are refused clearly."""

import collections
import math
import pathlib
from types import SimpleNamespace

import lightning as L
import numpy as np
import pytest
import torch

from mbw.boxes import tight_boxes
from mbw.codecs.heatmaps import HeatmapCodec
from mbw.datamodules.crops import KeypointCropDataset
from mbw.errors import ConfigError, InputError
from mbw.inference import predict_keypoints
from mbw.io.frames import ArraySource
from mbw.models.detector import KeypointDetector, load_detector
from mbw.sequence import MultiViewSequence, all_samples
from mbw.skeleton import Skeleton

COLOURS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
SKELETON = Skeleton(names=("nose", "left_ear", "right_ear"), bones=((0, 1), (0, 2)), pairs=((1, 2),))
TINY = dict(backbone="hrnet_tiny_w8", codec=HeatmapCodec(64, 16, 1.0))




def scene(n=4, views=1, size=(96, 80), seed=0):
    """Frames with a coloured dot per joint on a noisy background; W (N, V, 3, 2)."""
    rng = np.random.default_rng(seed)
    w, h = size
    yy, xx = np.mgrid[:h, :w]
    W = np.empty((n, views, 3, 2), np.float32)
    frames = [[] for _ in range(views)]
    for v in range(views):
        for i in range(n):
            img = rng.integers(90, 160, (h, w, 3)).astype(np.uint8)
            while True:
                pts = rng.uniform([15, 15], [w - 15, h - 15], (3, 2))
                if min(np.linalg.norm(pts[a] - pts[b]) for a, b in ((0, 1), (0, 2), (1, 2))) > 16:
                    break
            for j, (x, y) in enumerate(pts):
                img[(xx - x) ** 2 + (yy - y) ** 2 <= 9] = COLOURS[j]
            W[i, v] = pts
            frames[v].append(img)
    return MultiViewSequence([ArraySource(f) for f in frames]), W


def test_overfits_a_handful_of_crops():
    torch.manual_seed(0)
    seq, W = scene(n=4)
    box = tight_boxes(W)
    samples = all_samples(4, 1)
    ds = KeypointCropDataset(seq, samples, W, box, codec=TINY["codec"])
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4)))
    model = KeypointDetector.from_skeleton(SKELETON, photometric=False, **TINY)
    opt = torch.optim.Adam(model.parameters(), 3e-3)
    first = None
    for _ in range(60):
        loss = model.heatmap_loss(model(batch["image"]), batch["heatmap"], batch["weight"])
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.05 * first
    pred, conf = predict_keypoints(model, seq, samples, box, batch_size=4, progress=False)
    err = np.linalg.norm(pred - W, axis=-1)  # full-image pixels
    assert err.max() < 2.0, err
    assert conf.shape == (4, 1, 3) and (conf > 0.5).all()
    assert model.training  # predict_keypoints restores the mode


def test_predict_marks_unpredicted_samples_nan_and_flip_test_runs():
    seq, W = scene(n=3, views=2)
    model = KeypointDetector.from_skeleton(SKELETON, flip_test=True, **TINY)
    samples = np.array([[0, 1], [2, 0]])
    pred, conf = predict_keypoints(model, seq, samples, np.full((3, 2, 4), np.nan), progress=False)
    assert pred.shape == (3, 2, 3, 2) and conf.shape == (3, 2, 3)
    done = np.zeros((3, 2), bool)
    done[0, 1] = done[2, 0] = True
    assert np.isfinite(pred[done]).all() and np.isnan(pred[~done]).all()
    # the whole image is the box (no margin): predictions lie in the image's bounding square
    assert (pred[done] >= -9).all() and (pred[done] <= 96).all()


def test_flip_test_is_off_without_left_right_pairs():
    """Without pairs a mirrored left joint would be averaged with itself: the flip test must not run."""
    torch.manual_seed(0)
    unpaired = Skeleton(names=SKELETON.names, bones=SKELETON.bones)
    model = KeypointDetector.from_skeleton(unpaired, flip_test=True, **TINY).eval()
    plain = KeypointDetector.from_skeleton(unpaired, flip_test=False, **TINY).eval()
    plain.load_state_dict(model.state_dict())
    assert not model.flips and KeypointDetector.from_skeleton(SKELETON, flip_test=True, **TINY).flips
    images = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        for a, b in zip(model.predict_crops(images), plain.predict_crops(images), strict=True):
            assert torch.equal(a, b)


def _attached(model: KeypointDetector, **trainer) -> KeypointDetector:
    model._trainer = SimpleNamespace(**{"max_epochs": 6, "num_training_batches": 10, "optimizers": [],
                                        "current_epoch": 0, **trainer})
    return model


def test_lr_schedule_restarts_every_schedule_epochs_and_is_sized_in_epochs():
    model = _attached(KeypointDetector.from_skeleton(SKELETON, warmup_steps=5, schedule_epochs=3, **TINY))
    f = model.lr_factor
    assert f(0, 0, 100) == pytest.approx(0.2) and f(0, 4, 100) == pytest.approx(1.0)  # warm-up, 5 batches
    # the same point of the schedule, whatever the number of batches per epoch (a growing labeled set)
    half = 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi / 2))
    assert f(1, 50, 100) == pytest.approx(f(1, 200, 400)) == pytest.approx(half)
    assert f(2, 99, 100) < 0.03  # the end of an iteration is near the floor ...
    assert f(3, 0, 400) == pytest.approx(f(0, 0, 100))  # ... and the next one warms up again
    assert f(4, 200, 400) == pytest.approx(f(1, 50, 100))
    whole = _attached(KeypointDetector.from_skeleton(SKELETON, warmup_steps=5, **TINY), max_epochs=6)
    assert whole.lr_factor(3, 0, 100) == pytest.approx(half)
    with pytest.raises(ConfigError, match="schedule_epochs"):
        KeypointDetector.from_skeleton(SKELETON, schedule_epochs=0, **TINY)


def test_each_batch_sets_the_learning_rate_and_reseeds_from_the_detectors_own_seed():
    def draw(seed: int, epoch: int, batch_idx: int, noise: int) -> tuple[torch.Tensor, float, float]:
        model = KeypointDetector.from_skeleton(SKELETON, lr=1e-2, seed=seed, schedule_epochs=2, **TINY)
        opt = model.configure_optimizers()
        _attached(model, current_epoch=epoch, optimizers=[opt])
        torch.rand(noise)  # whatever ran before (data loading, a resume) must not matter
        model.on_train_batch_start(None, batch_idx)
        return torch.rand(4), opt.param_groups[0]["lr"], 1e-2 * model.lr_factor(epoch, batch_idx, 10)

    (a, lr, want), (b, _, _) = draw(0, 2, 5, 0), draw(0, 2, 5, 17)
    assert torch.equal(a, b) and lr == pytest.approx(want) and lr < 1e-2
    assert not torch.equal(a, draw(0, 2, 6, 0)[0]) and not torch.equal(a, draw(0, 3, 5, 0)[0])
    assert not torch.equal(a, draw(1, 2, 5, 0)[0])


class DotsDataModule(L.LightningDataModule):
    def __init__(self):
        super().__init__()
        self.seq, self.W = scene(n=6)
        self.box = tight_boxes(self.W)
        self.skeleton = SKELETON

    def _loader(self, frames, augment):
        samples = np.stack([frames, np.zeros_like(frames)], 1)
        ds = KeypointCropDataset(
            self.seq,
            samples,
            self.W,
            self.box,
            codec=TINY["codec"],  # the detector's (mbw fit links it)
            augment=augment,
            skeleton=self.skeleton,
        )
        return torch.utils.data.DataLoader(ds, batch_size=4, shuffle=augment)

    def train_dataloader(self):
        return self._loader(np.arange(4), True)

    def val_dataloader(self):
        return self._loader(np.arange(4, 6), False)


def _trainer(max_epochs: int, out_dir, accelerator: str = "cpu"):
    """A Trainer that keeps the best ``val/pck`` checkpoint (and the last) in ``out_dir``; bf16 on a GPU."""
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint

    ckpt = ModelCheckpoint(dirpath=out_dir, monitor="val/pck", mode="max", save_last=True,
                           filename="detector-{epoch:03d}", auto_insert_metric_name=False)
    return L.Trainer(max_epochs=max_epochs, accelerator=accelerator,
                     precision="bf16-mixed" if accelerator == "gpu" else "32-true", logger=False, callbacks=[ckpt],
                     enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                     log_every_n_steps=10, default_root_dir=str(out_dir))


def test_lightning_fit_selects_on_validation_and_saves_the_skeleton(tmp_path):
    torch.manual_seed(0)
    model = KeypointDetector.from_skeleton(SKELETON, **TINY)  # mbw fit links the same from the datamodule
    trainer = _trainer(max_epochs=3, out_dir=tmp_path)
    dm = DotsDataModule()
    trainer.fit(model, datamodule=dm)
    assert {"val/pck", "val/nme", "val/loss", "train/loss_epoch"} <= set(trainer.callback_metrics)
    best = trainer.checkpoint_callback.best_model_path
    assert best and trainer.checkpoint_callback.monitor == "val/pck"
    loaded = load_detector(best, skeleton=SKELETON)
    assert loaded.hparams.joint_names == list(SKELETON.names)
    assert [tuple(p) for p in loaded.hparams.flip_pairs] == [(1, 2)]
    assert loaded.skeleton == SKELETON
    # the codec it was trained with, kept as plain values (the checkpoint loads with weights_only)
    assert loaded.codec == TINY["codec"] and loaded.codec != HeatmapCodec()
    assert torch.load(best, weights_only=True)["hyper_parameters"]["codec"] == {"input_size": 64, "heatmap_size": 16,
                                                                               "sigma": 1.0}
    # and Lightning's own loader rebuilds the codec from those values
    assert KeypointDetector.load_from_checkpoint(best, map_location="cpu").codec == TINY["codec"]
    # the loaded checkpoint predicts exactly what the in-memory best model predicts
    again = load_detector(best)
    a, _ = predict_keypoints(loaded, dm.seq, all_samples(6, 1), dm.box, progress=False)
    b, _ = predict_keypoints(again, dm.seq, all_samples(6, 1), dm.box, progress=False)
    assert np.allclose(a, b)
    # initial weights from a local file
    init = KeypointDetector.from_skeleton(SKELETON, init_weights=best, **TINY)
    assert torch.equal(init.head[-1].weight, loaded.head[-1].weight)


def test_head_channels_set_the_heads_width_and_travel_with_the_checkpoint(tmp_path):
    default = KeypointDetector.from_skeleton(SKELETON, **TINY)
    assert default.head[0].out_channels == max(32, default.backbone.out_channels // 2)
    model = KeypointDetector.from_skeleton(SKELETON, head_channels=40, **TINY)
    assert model.head[0].out_channels == 40 and model.head[-1].in_channels == 40
    path = tmp_path / "narrow.ckpt"
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}, path)
    loaded = load_detector(path, skeleton=SKELETON)
    assert loaded.head[0].out_channels == 40
    assert torch.equal(loaded.head[0].weight, model.head[0].weight)
    # a checkpoint written before head_channels existed loads with the width it was trained with
    old = tmp_path / "old.ckpt"
    hp = {k: v for k, v in default.hparams.items() if k != "head_channels"}
    torch.save({"state_dict": default.state_dict(), "hyper_parameters": hp}, old)
    assert load_detector(old, skeleton=SKELETON).head[0].out_channels == default.head[0].out_channels
    bad = tmp_path / "bad.ckpt"
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": {**dict(model.hparams), "head_channels": 0}}, bad)
    with pytest.raises(InputError, match="checkpoint does not match the detector .*head_channels"):
        load_detector(bad)


def test_bad_checkpoints_are_refused(tmp_path):
    with pytest.raises(InputError, match="checkpoint not found"):
        load_detector(tmp_path / "nope.ckpt")
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_detector(junk)
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}, "epoch": 1}, other)
    with pytest.raises(InputError, match="not an mbw detector checkpoint"):
        load_detector(other)
    model = KeypointDetector.from_skeleton(SKELETON, **TINY)
    good = tmp_path / "good.ckpt"
    torch.save({"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}, good)
    assert load_detector(good, skeleton=SKELETON).hparams.num_joints == 3
    # numpy values stored by callbacks are fine; any other global is refused before it runs
    with_numpy = tmp_path / "numpy.ckpt"
    ck = {"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}
    torch.save({**ck, "callbacks": {"history": [np.float64(0.5), np.arange(3)]}}, with_numpy)
    assert load_detector(with_numpy).hparams.num_joints == 3
    hostile = tmp_path / "hostile.ckpt"
    torch.save({**ck, "callbacks": {"x": collections.OrderedDict, "y": pathlib.PurePosixPath("a")}}, hostile)
    with pytest.raises(InputError, match="refusing to load: the checkpoint references"):
        load_detector(hostile)
    for codec in ({"input_size": 64, "heatmap_size": 128, "sigma": 1.0}, {"input_size": 64}, None):
        bad_codec = tmp_path / "codec.ckpt"
        torch.save({**ck, "hyper_parameters": {**ck["hyper_parameters"], "codec": codec}}, bad_codec)
        with pytest.raises(InputError, match="no valid heatmap codec"):
            load_detector(bad_codec)
    with pytest.raises(InputError, match="another skeleton"):
        load_detector(good, skeleton=Skeleton(names=("a", "b", "c")))
    with pytest.raises(InputError, match="trained on 3 joints"):
        load_detector(good, skeleton=Skeleton.generic(5))
    with pytest.raises(InputError, match="initial weights file not found"):
        KeypointDetector(num_joints=3, init_weights=str(tmp_path / "missing.pt"), **TINY)


def test_unknown_backbone_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown detector backbone"):
        KeypointDetector(num_joints=3, backbone="resnet_nope")


@pytest.mark.gpu
def test_gpu_bf16_training_and_inference_with_hrnet_w32(tmp_path):
    torch.manual_seed(0)
    model = KeypointDetector(num_joints=3, backbone="hrnet_w32", codec=HeatmapCodec(64, 16, 1.0))
    trainer = _trainer(max_epochs=2, out_dir=tmp_path, accelerator="gpu")
    assert trainer.precision == "bf16-mixed"
    dm = DotsDataModule()
    trainer.fit(model, datamodule=dm)
    assert np.isfinite(float(trainer.callback_metrics["train/loss_epoch"]))
    pred, conf = predict_keypoints(model.cuda(), dm.seq, all_samples(6, 1), dm.box, progress=False)
    assert np.isfinite(pred).all() and np.isfinite(conf).all()
