"""The base DataModule: category hooks, held-out split, crop budget; the MBW-Zoo and DLC subclasses."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.codecs.heatmaps import HeatmapCodec
from mbw.datamodules import DeepLabCutDataModule, MBWZooDataModule
from mbw.datamodules.dlc import frame_number
from mbw.errors import ConfigError, InputError
from mbw.labels import LabelSet


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from mbw.synth import generate_scene, write_scene

    out = tmp_path_factory.mktemp("dm") / "scene"
    write_scene(generate_scene(views=2, frames=20, size=(64, 48), seed=1, label_fraction=0.15), out)
    return out


def test_zoo_datamodule_loads_and_splits(scene):
    dm = MBWZooDataModule(root=scene, codec=HeatmapCodec(32, 8), batch_size=4, val_fraction=0.3)
    assert dm.num_joints == 20 and len(dm.flip_pairs) > 0  # skeleton.json is read before setup
    dm.setup("fit")
    assert dm.labels.W.shape == (20, 2, 20, 2) and dm.ground_truth.proj.shape == (20, 2, 3, 4)
    # grow the labeled set: the split is by frame and stable across rebuilds
    acc = np.ones((20, 2), bool)
    dm.set_labels(LabelSet(W=dm.ground_truth.W, manual=dm.manual, accepted=acc))
    train, val = dm.labeled_samples("train"), dm.labeled_samples("val")
    assert len(train) + len(val) == 40 and len(val) > 0
    assert not set(train[:, 0]) & set(val[:, 0])
    np.testing.assert_array_equal(val, dm.labeled_samples("val"))
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (4, 3, 32, 32) and batch["heatmap"].shape == (4, 20, 8, 8)


def test_without_the_detectors_codec_the_data_loads_but_makes_no_crops(scene):
    dm = MBWZooDataModule(root=scene)  # mbw fit links the detector's codec in; a script passes it
    dm.setup("fit")
    assert dm.codec is None and dm.labels is not None
    with pytest.raises(ValueError, match="MBWZooDataModule has no codec: give it the detector's"):
        dm.train_dataloader()


def test_samples_per_epoch_sets_the_crop_budget(scene):
    dm = MBWZooDataModule(root=scene, codec=HeatmapCodec(32, 8), batch_size=5, samples_per_epoch=15)
    dm.setup("fit")
    loader = dm.train_dataloader()
    assert sum(len(b["frame"]) for b in loader) == 15  # drawn with replacement from a few labels


def test_manual_share_sets_the_manual_labels_share_of_the_crops(scene):
    def manual_share_of_draws(share: float) -> float:
        dm = MBWZooDataModule(root=scene, codec=HeatmapCodec(32, 8), batch_size=50, samples_per_epoch=2000,
                              manual_share=share, augment=False)
        dm.setup("fit")
        dm.set_labels(LabelSet(W=dm.ground_truth.W, manual=dm.manual, accepted=np.ones((20, 2), bool)))
        train = dm.labeled_samples("train")
        is_manual = dm.manual[train[:, 0], train[:, 1]]
        assert 0 < is_manual.sum() < len(train) / 4  # a few manual samples among many pseudo-labels
        drawn = list(iter(dm.train_dataloader().sampler))
        return float(is_manual[drawn].mean()), float(is_manual.mean())

    drawn, base = manual_share_of_draws(0.0)
    assert abs(drawn - base) < 0.04  # every labeled sample alike
    drawn, _ = manual_share_of_draws(0.5)
    assert abs(drawn - 0.5) < 0.04
    with pytest.raises(ConfigError, match="manual_share must be in"):
        MBWZooDataModule(root=scene, manual_share=1.0)


def test_the_loaders_decode_each_labeled_frame_once_per_iteration(scene):
    import torch

    dm = MBWZooDataModule(root=scene, codec=HeatmapCodec(32, 8), batch_size=5, samples_per_epoch=30)
    dm.setup("fit")
    dm.set_labels(LabelSet(W=dm.ground_truth.W, manual=dm.manual, accepted=np.ones((20, 2), bool)))
    first = [b["image"] for b in dm.train_dataloader()]
    cache = dm.crop_dataset(dm.labeled_samples("train"), False).seq  # one cache for every loader
    assert 0 < len(cache) <= 40 and cache is dm.crop_dataset(dm.labeled_samples("val"), False).seq
    dm.set_labels(LabelSet(W=dm.ground_truth.W, manual=dm.manual, accepted=np.ones((20, 2), bool)))
    assert dm.crop_dataset(dm.labeled_samples("train"), False).seq is not cache  # a new iteration
    off = MBWZooDataModule(root=scene, codec=HeatmapCodec(32, 8), batch_size=5, samples_per_epoch=30,
                           frame_cache_mb=0)
    off.setup("fit")
    off.set_labels(LabelSet(W=dm.ground_truth.W, manual=dm.manual, accepted=np.ones((20, 2), bool)))
    assert off.crop_dataset(off.labeled_samples("train"), False).seq is off.sequence
    for a, b in zip(first, (b["image"] for b in off.train_dataloader()), strict=True):
        assert torch.equal(a, b)  # the same crops


def test_missing_root_and_layout_are_one_line_errors(tmp_path):
    with pytest.raises(InputError, match="data folder not found"):
        MBWZooDataModule(root=tmp_path / "nope").setup("fit")
    (tmp_path / "images").mkdir()
    with pytest.raises(InputError, match="missing 'annot' folder"):
        MBWZooDataModule(root=tmp_path).setup("fit")


def test_frame_number_of_dlc_rows():
    assert frame_number("12", "x.csv") == 12
    assert frame_number("labeled-data/cam1/img0042.png", "x.csv") == 42
    with pytest.raises(InputError, match="frame number"):
        frame_number("labeled-data/cam1/img.png", "x.csv")


def test_dlc_datamodule_reads_csv_labels(scene, tmp_path):
    from mbw.io.dlc import write_dlc_csv
    from mbw.io.zoo import load_zoo

    zoo = load_zoo(scene / "annot")
    csvs = []
    for v in range(2):
        rows = np.nonzero(zoo.manual[:, v])[0]
        path = tmp_path / f"cam{v}.csv"
        write_dlc_csv(path, zoo.W_gt[rows, v], np.ones((len(rows), 20)), [f"j{i}" for i in range(20)],
                      index=[str(r) for r in rows])
        csvs.append(str(path))
    dm = DeepLabCutDataModule(videos=[str(scene / "images" / n) for n in zoo.view_names], labels=csvs)
    dm.setup("fit")
    np.testing.assert_array_equal(dm.manual, zoo.manual)
    np.testing.assert_allclose(dm.W_manual[zoo.manual], zoo.W_gt[zoo.manual], atol=1e-3)
    with pytest.raises(InputError, match="one CSV per view"):
        DeepLabCutDataModule(videos=["a", "b"], labels=["a.csv"])


def test_a_skeleton_file_without_pairs_gets_them_from_the_joint_names(scene, tmp_path, caplog):
    import json
    import logging
    import shutil

    root = tmp_path / "scene"
    shutil.copytree(scene, root)
    sk = json.loads((root / "skeleton.json").read_text())
    declared = sorted(tuple(sorted(p)) for p in sk.pop("pairs"))
    (root / "skeleton.json").write_text(json.dumps(sk))
    with caplog.at_level(logging.INFO):
        dm = MBWZooDataModule(root=root, codec=HeatmapCodec(32, 8))
        assert sorted(tuple(sorted(p)) for p in dm.flip_pairs) == declared
    assert "inferred from the joint names: left_ear/right_ear" in caplog.text
