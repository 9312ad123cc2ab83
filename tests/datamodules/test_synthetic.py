"""The synthetic DataModule generates and caches the scene of its category and reads it back."""

from __future__ import annotations

from mbw.datamodules.synthetic import SyntheticDataModule


def test_human_category_is_generated_cached_and_read(tmp_path) -> None:
    dm = SyntheticDataModule(views=2, frames=6, width=64, height=48, label_fraction=0.4,
                             cache_dir=str(tmp_path), category="human")
    folders = [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")]
    assert len(folders) == 1 and "human_static" in folders[0]
    assert dm.scene_params["category"] == "human"
    again = SyntheticDataModule(views=2, frames=6, width=64, height=48, label_fraction=0.4,
                                cache_dir=str(tmp_path), category="human")
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == folders
    assert again.scene_params == dm.scene_params
