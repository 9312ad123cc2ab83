"""A full disk while writing outputs: the writers raise ``OSError(ENOSPC)`` naming the file,
the previous outputs stay byte-identical, and no temporary file is left; the CLI turns it into
one line (``mbw: error: cannot write FILE: No space left on device``) and exit code 2.

The disk is filled by patching :mod:`mbw.io.atomic` (every mbw writer goes through it): its
``os.fsync`` raises ENOSPC from the k-th file on (as a delayed-allocation filesystem reports a
full disk at flush time), or a writer's serialiser writes half its bytes and then raises (a
full disk at ``write()`` time).
"""

from __future__ import annotations

import errno
import os
import types
from pathlib import Path

import numpy as np
import pytest

import mbw.io.atomic as atomic
from mbw.cli import main
from mbw.io.dlc import read_dlc_csv, write_dlc_csv
from mbw.io.zoo import make_frames, read_view, save_zoo
from mbw.labels import LabelSet

ENOSPC = os.strerror(errno.ENOSPC)


class _FullDisk:
    """Stands in for ``os`` inside :mod:`mbw.io.atomic`: ``fsync`` fails from call ``ok + 1`` on."""

    def __init__(self, ok: int) -> None:
        self.ok, self.calls = ok, 0

    def __getattr__(self, name: str):
        return getattr(os, name)

    def fsync(self, fd: int) -> None:
        self.calls += 1
        if self.calls > self.ok:
            raise OSError(errno.ENOSPC, ENOSPC)
        os.fsync(fd)


def fill_disk(monkeypatch: pytest.MonkeyPatch, ok: int = 0) -> _FullDisk:
    fake = _FullDisk(ok)
    monkeypatch.setattr(atomic, "os", fake)
    return fake


def _half_then_enospc(obj, fh, protocol: int = 4) -> None:
    """``pickle.dump`` on a disk that fills up half-way through the file."""
    import pickle

    data = pickle.dumps(obj, protocol=protocol)
    fh.write(data[: len(data) // 2])
    raise OSError(errno.ENOSPC, ENOSPC)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _no_temporaries(folder: Path) -> None:
    left = [p.name for p in folder.rglob("*") if p.name.endswith(".tmp") or p.name.startswith(".")]
    assert not left, f"temporary files left: {left}"


def _frames(seed: int, n: int = 5, v: int = 3, p: int = 4) -> list[list[dict]]:
    W = np.random.default_rng(seed).uniform(0, 90, (n, v, p, 2))
    return make_frames(W, W_pred=W + 1)


@pytest.mark.parametrize("ok", [0, 1, 2])
def test_save_zoo_keeps_the_previous_set(tmp_path: Path, monkeypatch, ok: int) -> None:
    out = tmp_path / "annot"
    names = ["CAM_1", "CAM_2", "CAM_3"]
    save_zoo(out, names, _frames(0))
    before = _snapshot(out)
    fill_disk(monkeypatch, ok)  # the (ok + 1)-th of the three files hits the full disk
    with pytest.raises(OSError) as info:
        save_zoo(out, names, _frames(1))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(out)
    assert _snapshot(out) == before  # all three old files, none new
    _no_temporaries(out)
    monkeypatch.undo()
    np.testing.assert_array_equal(read_view(out / "CAM_2.pkl")[0]["W_GT"], _frames(0)[1][0]["W_GT"])


def test_save_zoo_full_at_write_time(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "annot"
    save_zoo(out, ["CAM_1", "CAM_2"], _frames(0, v=2))
    before = _snapshot(out)
    monkeypatch.setattr("mbw.io.zoo.pickle", types.SimpleNamespace(dump=_half_then_enospc))
    with pytest.raises(OSError) as info:
        save_zoo(out, ["CAM_1", "CAM_2"], _frames(1, v=2))
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(out)
    assert _snapshot(out) == before
    _no_temporaries(out)


@pytest.mark.parametrize("ok", [0, 1])
def test_labelset_save_keeps_the_previous_pair(tmp_path: Path, monkeypatch, ok: int) -> None:
    path = tmp_path / "labels.npz"
    W = np.random.default_rng(0).uniform(0, 90, (6, 2, 4, 2)).astype(np.float32)
    LabelSet(W=W, manual=np.ones((6, 2), bool), meta={"iteration": 0}).save(path)
    before = _snapshot(tmp_path)
    fill_disk(monkeypatch, ok)  # fails on the .npz (ok=0) or on its .json sidecar (ok=1)
    with pytest.raises(OSError) as info:
        LabelSet(W=W + 1, manual=np.zeros((6, 2), bool), meta={"iteration": 1}).save(path)
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(tmp_path)
    assert _snapshot(tmp_path) == before
    _no_temporaries(tmp_path)
    monkeypatch.undo()
    old = LabelSet.load(path)
    assert old.meta == {"iteration": 0} and np.array_equal(old.W, W)


def test_write_dlc_csv_keeps_the_previous_file(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "CAM_1.csv"
    W = np.random.default_rng(0).uniform(0, 90, (5, 3, 2))
    write_dlc_csv(path, W, None, ["a", "b", "c"])
    before = _snapshot(tmp_path)
    fill_disk(monkeypatch)
    with pytest.raises(OSError) as info:
        write_dlc_csv(path, W + 1, None, ["a", "b", "c"])
    assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert _snapshot(tmp_path) == before
    _no_temporaries(tmp_path)
    monkeypatch.undo()
    np.testing.assert_allclose(read_dlc_csv(path)[0], W, rtol=1e-6)


def test_lift_cli_on_a_full_disk(tmp_path: Path, monkeypatch, capsys, lift_dir: Path, mbw) -> None:
    out = tmp_path / "lifted"
    argv = ["lift", "--input", str(lift_dir), "--output", str(out), "--max-steps", "30"]
    assert main(argv) == 0
    capsys.readouterr()
    before, inputs = _snapshot(out), mbw.tree_hash(lift_dir)
    fill_disk(monkeypatch, ok=1)  # CAM_1.pkl written, CAM_2.pkl hits the full disk
    assert main([*argv, "--seed", "1"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err[-1] == f"mbw: error: cannot write {out}: {ENOSPC}", err
    assert "Traceback" not in "\n".join(err)
    assert _snapshot(out) == before and mbw.tree_hash(lift_dir) == inputs
    _no_temporaries(out)


def test_track_cli_on_a_full_disk(tmp_path: Path, monkeypatch, capsys, scene_dir: Path, mbw) -> None:
    out = tmp_path / "tracked"
    (out / "annot").mkdir(parents=True)
    previous = _frames(7, n=3, v=2)
    save_zoo(out / "annot", ["CAM_1", "CAM_2"], previous)  # an earlier run's result
    before, inputs = _snapshot(out / "annot"), mbw.tree_hash(scene_dir)
    fill_disk(monkeypatch)
    assert main(["track", "--input", str(scene_dir), "--output", str(out), "--no-progress"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err[-1] == f"mbw: error: cannot write {out / 'annot'}: {ENOSPC}", err
    assert _snapshot(out / "annot") == before and mbw.tree_hash(scene_dir) == inputs
    _no_temporaries(out)
