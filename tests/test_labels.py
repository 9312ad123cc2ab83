"""Tests for LabelSet (mbw.labels): defaults, save/load round trip, atomic writes, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.labels import LabelSet, Source


def _labels(n: int = 4, v: int = 2, p: int = 3, seed: int = 0) -> LabelSet:
    rng = np.random.default_rng(seed)
    W = rng.uniform(0, 100, (n, v, p, 2))
    W[1, 0] = np.nan
    W[2, 1, 2] = np.nan
    manual = np.zeros((n, v), bool)
    manual[0] = True
    return LabelSet(W=W, manual=manual, meta={"iteration": np.int64(2), "threshold": np.float32(0.5)})


def test_defaults_and_shapes() -> None:
    ls = _labels()
    assert ls.W.dtype == np.float32 and ls.W.shape == (4, 2, 3, 2)
    assert (ls.num_frames, ls.num_views, ls.num_joints) == (4, 2, 3)
    np.testing.assert_array_equal(ls.accepted, ls.manual)
    assert ls.accepted is not ls.manual
    np.testing.assert_array_equal(ls.source[0], [Source.MANUAL] * 2)
    np.testing.assert_array_equal(ls.source[1:], Source.NONE)
    assert ls.S.shape == (4, 3, 3) and np.isnan(ls.S).all()
    assert ls.box.shape == (4, 2, 4) and np.isnan(ls.residual).all()
    assert ls.mask.shape == (4, 2, 3) and not ls.mask[1, 0].any() and not ls.mask[2, 1, 2]
    np.testing.assert_array_equal(ls.labeled_fraction(), [0.25, 0.25])
    with pytest.raises(ValueError):
        LabelSet(W=np.zeros((4, 2, 3)), manual=np.zeros((4, 2), bool))


def test_copy_is_deep() -> None:
    ls = _labels()
    c = ls.copy()
    c.W[0] = 0
    c.meta["iteration"] = 9
    assert not (ls.W[0] == 0).all() and ls.meta["iteration"] == 2


def test_save_load_round_trip(tmp_path: Path) -> None:
    ls = _labels()
    ls.residual[0] = 0.1
    ls.accepted[3, 1] = True
    ls.source[3, 1] = Source.FLOW
    ls.S[0] = 1.5
    ls.box[0, 0] = [1, 2, 3, 4]
    path = tmp_path / "out" / "labels.npz"
    ls.save(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["labels.json", "labels.npz"]
    back = LabelSet.load(path)
    for k in ("W", "manual", "residual", "accepted", "source", "S", "box", "joint_state", "likelihood"):
        a, b = getattr(ls, k), getattr(back, k)
        assert a.dtype == b.dtype, k
        np.testing.assert_array_equal(a, b, err_msg=k)  # NaNs compare equal here
    assert back.meta == {"iteration": 2, "threshold": 0.5}


def test_failed_save_leaves_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "labels.npz"
    _labels(seed=0).save(path)
    before = path.read_bytes()

    def broken(f, **arrays):  # writes half a file, then fails
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        _labels(seed=1).save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.json", "labels.npz"]  # no temp files
    monkeypatch.undo()
    np.testing.assert_array_equal(LabelSet.load(path).W, _labels(seed=0).W)


def test_load_bad_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="file not found"):
        LabelSet.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    for data in (b"not an npz at all", b"PK\x03\x04 truncated zip"):
        bad.write_bytes(data)
        with pytest.raises(InputError) as e:
            LabelSet.load(bad)
        assert str(e.value).startswith(str(bad)) and "\n" not in str(e.value)
    np.savez(tmp_path / "partial.npz", W=np.zeros((1, 1, 1, 2)))  # lacks the other arrays
    with pytest.raises(InputError, match="not a readable label set"):
        LabelSet.load(tmp_path / "partial.npz")
    good = tmp_path / "good.npz"
    _labels().save(good)
    (tmp_path / "good.json").write_text("{broken")
    with pytest.raises(InputError) as e:
        LabelSet.load(good)
    assert str(e.value).startswith(str(tmp_path / "good.json"))


def test_load_inconsistent_shapes(tmp_path: Path) -> None:
    ls = _labels()
    arrays = {k: getattr(ls, k) for k in ("W", "manual", "residual", "accepted", "source", "S", "box")}
    arrays["residual"] = np.zeros((5, 5))
    np.savez(tmp_path / "odd.npz", **arrays)
    with pytest.raises(InputError, match="odd.npz"):
        LabelSet.load(tmp_path / "odd.npz")


def test_per_joint_states_default_from_the_sample_and_load_from_files_written_before_them(tmp_path: Path) -> None:
    from mbw.labels import JointState

    W = np.ones((3, 2, 4, 2), np.float32)
    W[1, 1, 3] = np.nan
    manual = np.zeros((3, 2), bool)
    manual[0, 0] = True
    accepted = manual.copy()
    accepted[1, 1] = True
    labels = LabelSet(W=W, manual=manual, accepted=accepted)
    assert (labels.joint_state[0, 0] == JointState.ACCEPTED).all()
    assert (labels.joint_state[2] == JointState.REJECTED).all()
    assert list(labels.joint_state[1, 1]) == [JointState.ACCEPTED] * 3 + [JointState.NONE]
    assert (labels.likelihood[0, 0] == 1).all() and np.isnan(labels.likelihood[1]).all()
    assert labels.complete[1, 1] and not labels.complete[2, 0]
    # an old file: no joint_state/likelihood arrays
    path = tmp_path / "old.npz"
    np.savez(path, W=W, manual=manual, residual=labels.residual, accepted=accepted, source=labels.source, S=labels.S,
             box=labels.box)
    old = LabelSet.load(path)
    np.testing.assert_array_equal(old.joint_state, labels.joint_state)
    labels.joint_state[1, 1, 0] = JointState.CORRECTED
    labels.likelihood[1, 1, 0] = 0.25
    labels.save(tmp_path / "new.npz")
    new = LabelSet.load(tmp_path / "new.npz")
    assert new.joint_state[1, 1, 0] == JointState.CORRECTED and new.likelihood[1, 1, 0] == 0.25
