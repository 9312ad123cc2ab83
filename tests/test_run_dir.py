"""The run directory's layout: its paths, its completed iterations, its config, and sources.json."""

from __future__ import annotations

import os

import pytest

from mbw.errors import InputError
from mbw.run_dir import RunDir, Sources


def test_paths_and_completed_iterations(tmp_path):
    run = RunDir(str(tmp_path))
    assert run.root == tmp_path and not run.is_finished() and run.last_iteration() is None
    assert run.iteration_labels(3) == tmp_path / "iterations" / "iter_03" / "labels.npz"
    assert run.last_checkpoint == tmp_path / "checkpoints" / "last.ckpt"
    assert (run.detector, run.frames_to_label) == (tmp_path / "detector.ckpt", tmp_path / "frames_to_label.csv")
    assert run.sources_file == tmp_path / "labels" / "sources.json"
    for k in (0, 1, 10):
        run.iteration(k).mkdir(parents=True)
        run.iteration_labels(k).write_bytes(b"")
    run.iteration(2).mkdir()  # an iteration killed before its labels were saved
    (run.iterations / "iter_xx").mkdir()
    run.labels.mkdir()
    assert run.completed_iterations() == [0, 1, 10] and run.last_iteration() == 10 and run.is_finished()


def test_the_config_in_the_run_folder_comes_before_the_newest_in_its_logs(tmp_path):
    run = RunDir(tmp_path)
    assert run.config() is None
    for k, t in ((0, 100), (1, 200)):
        d = tmp_path / "lightning_logs" / f"version_{k}"
        d.mkdir(parents=True)
        (d / "config.yaml").write_text("{}\n")
        os.utime(d / "config.yaml", (t, t))
    assert run.config() == tmp_path / "lightning_logs" / "version_1" / "config.yaml"
    (tmp_path / "config.yaml").write_text("{}\n")
    assert run.config() == tmp_path / "config.yaml"


def test_sources_round_trip_and_bad_ones_name_the_file(tmp_path):
    run = RunDir(tmp_path)
    with pytest.raises(InputError, match="sources.json: not found"):
        run.read_sources()
    run.labels.mkdir()
    src = Sources(videos={"CAM_1": "/v/a.mp4"}, offsets={"CAM_1": 0, "CAM_2": 3})
    run.write_sources(src)
    assert '"names"' not in run.sources_file.read_text()  # written only when the views were renamed
    assert run.read_sources() == src
    src.names = {"CAM_1": "left", "CAM_2": "right"}
    run.write_sources(src)
    assert run.read_sources() == src
    run.sources_file.write_text('{"offsets": {"CAM_1": "half"}}')
    with pytest.raises(InputError, match="sources.json: not a sources JSON"):
        run.read_sources()
    run.sources_file.write_text("{")
    with pytest.raises(InputError, match="sources.json: not a readable sources JSON"):
        run.read_sources()
