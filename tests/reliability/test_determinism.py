"""Determinism and input safety of successful runs: ``synth``, ``lift`` and ``track`` run twice
with the same seed on the same input (as separate processes) give byte-identical pickles and
identical arrays; the input folders are bit-identical afterwards; the manual labels (``W_GT``)
in every output are bit-identical to the input's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbw.io.zoo import read_view

pytestmark = pytest.mark.slow  # whole commands in subprocesses: minutes


@pytest.fixture(scope="module")
def twice(tmp_path_factory, scene_dir: Path, lift_dir: Path, mbw) -> dict:
    """Each command run twice into two fresh output folders, all six as real processes."""
    tmp = tmp_path_factory.mktemp("det")
    before = {"scene": mbw.tree_hash(scene_dir), "lift": mbw.tree_hash(lift_dir)}
    jobs, outs = [], {}
    for k in ("a", "b"):
        outs[("synth", k)] = tmp / f"synth_{k}"
        jobs.append(["synth", "--out", outs[("synth", k)], "--views", "2", "--frames", "6", "--size", "48x40",
                     "--seed", "3", "--label-fraction", "0.5"])
        outs[("lift", k)] = tmp / f"lift_{k}"
        jobs.append(["lift", "--input", lift_dir, "--output", outs[("lift", k)], "--max-steps", "30",
                     "--seed", "5"])
        outs[("track", k)] = tmp / f"track_{k}"
        jobs.append(["track", "--input", scene_dir, "--output", outs[("track", k)], "--no-progress"])
    results = mbw.run_preloaded(jobs, workers=2)
    for args, r in zip(jobs, results, strict=True):
        assert r.rc == 0, f"mbw {' '.join(map(str, args))}\n{r.stderr[-3000:]}"
    after = {"scene": mbw.tree_hash(scene_dir), "lift": mbw.tree_hash(lift_dir)}
    return {"outs": outs, "before": before, "after": after}


def _pickles(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*.pkl"))}


def test_inputs_untouched(twice) -> None:
    assert twice["after"] == twice["before"]


def test_synth_is_deterministic(twice, mbw) -> None:
    a, b = twice["outs"][("synth", "a")], twice["outs"][("synth", "b")]
    ha, hb = mbw.tree_hash(a), mbw.tree_hash(b)
    # images, annotation pickles, skeleton and scene description byte for byte
    assert {k: v for k, v in ha.items() if k != "ground_truth.npz"} == \
        {k: v for k, v in hb.items() if k != "ground_truth.npz"}
    assert any(k.endswith(".jpg") for k in ha) and "annot/CAM_2.pkl" in ha
    # the .npz zip records write times; its arrays are identical
    with np.load(a / "ground_truth.npz") as za, np.load(b / "ground_truth.npz") as zb:
        assert za.files == zb.files
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)


def test_lift_is_deterministic(twice) -> None:
    a, b = twice["outs"][("lift", "a")], twice["outs"][("lift", "b")]
    pa, pb = _pickles(a), _pickles(b)
    assert sorted(pa) == ["CAM_1.pkl", "CAM_2.pkl"]
    assert pa == pb


def test_track_is_deterministic(twice) -> None:
    a, b = twice["outs"][("track", "a")], twice["outs"][("track", "b")]
    pa, pb = _pickles(a), _pickles(b)
    assert sorted(pa) == ["annot/CAM_1.pkl", "annot/CAM_2.pkl"]
    assert pa == pb


@pytest.mark.parametrize("command", ["lift", "track"])
def test_manual_labels_bit_identical(twice, command: str, scene_dir: Path, lift_dir: Path) -> None:
    src = lift_dir if command == "lift" else scene_dir / "annot"
    out = twice["outs"][(command, "a")]
    out = out if command == "lift" else out / "annot"
    for cam in ("CAM_1", "CAM_2"):
        old, new = read_view(src / f"{cam}.pkl"), read_view(out / f"{cam}.pkl")
        assert len(old) == len(new)
        for f_old, f_new in zip(old, new, strict=True):
            a, b = np.asarray(f_old["W_GT"]), np.asarray(f_new["W_GT"])
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
