"""Tests for the MBW-Zoo annotation reader/writer (mbw.io.zoo)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError, UnsafePickleError
from mbw.io.zoo import (
    load_zoo,
    make_frames,
    natural_key,
    read_view,
    save_zoo,
    view_files,
    write_view,
)
from mbw.skeleton import Skeleton

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "multiview-keypoints"


def _arrays(n: int = 5, v: int = 2, p: int = 4, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    W = rng.uniform(0, 100, (n, v, p, 2)).astype(np.float32)
    W[1] = np.nan  # an unlabeled frame
    W[2, 0, 1] = np.nan  # a missing joint
    return {
        "W_gt": W,
        "W_pred": rng.uniform(0, 100, (n, v, p, 2)).astype(np.float32),
        "S_pred": rng.normal(size=(n, p, 3)).astype(np.float32),
        "bbox": rng.uniform(0, 100, (n, v, 4)).astype(np.float32),
        "confidence": rng.uniform(size=(n, v)) > 0.5,
    }


def _dump(path: Path, obj: object) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=4))
    return path


def test_round_trip_equal_with_nans(tmp_path: Path) -> None:
    a = _arrays()
    frames = make_frames(**a)
    paths = save_zoo(tmp_path / "annot", ["CAM_1", "CAM_2"], frames)
    assert [p.name for p in paths] == ["CAM_1.pkl", "CAM_2.pkl"]
    z = load_zoo(tmp_path / "annot", Skeleton.generic(4))
    assert z.view_names == ["CAM_1", "CAM_2"]
    assert z.W_gt.dtype == np.float32 and z.W_gt.shape == (5, 2, 4, 2)
    np.testing.assert_array_equal(z.W_gt, a["W_gt"])  # NaNs in the same places
    np.testing.assert_array_equal(z.W_pred, a["W_pred"])
    np.testing.assert_array_equal(z.S_pred, np.broadcast_to(a["S_pred"][:, None], (5, 2, 4, 3)))
    np.testing.assert_array_equal(z.bbox, a["bbox"])
    np.testing.assert_array_equal(z.confidence, a["confidence"])
    expected_manual = np.ones((5, 2), bool)
    expected_manual[1] = False
    np.testing.assert_array_equal(z.manual, expected_manual)
    # write -> read of the raw dicts is exact too
    write_view(tmp_path / "again.pkl", z.frames[0])
    again = read_view(tmp_path / "again.pkl")
    np.testing.assert_array_equal(again[2]["W_GT"], z.frames[0][2]["W_GT"])


def test_only_w_gt_leaves_others_none(tmp_path: Path) -> None:
    save_zoo(tmp_path, ["CAM_1"], make_frames(_arrays(v=1)["W_gt"]))
    z = load_zoo(tmp_path)
    assert z.W_pred is None and z.S_pred is None and z.bbox is None and z.confidence is None
    assert z.S_gt is None


def test_old_key_w_pred_and_lists_become_float_arrays(tmp_path: Path) -> None:
    frames = [{"W_GT": [[1, 2], [3, 4]], "W_Pred": np.array([[1, 1], [2, 2]], np.int64), "name": "x"}]
    _dump(tmp_path / "CAM_1.pkl", frames)
    got = read_view(tmp_path / "CAM_1.pkl")
    assert "W_Pred" not in got[0]
    assert got[0]["W_Predictions"].dtype.kind == "f"
    assert isinstance(got[0]["W_GT"], np.ndarray) and got[0]["W_GT"].dtype.kind == "f"
    assert got[0]["name"] == "x"
    z = load_zoo(tmp_path)
    np.testing.assert_array_equal(z.W_pred[0, 0], [[1, 1], [2, 2]])


def test_natural_sort_of_views(tmp_path: Path) -> None:
    for k in (10, 2, 1):
        _dump(tmp_path / f"CAM_{k}.pkl", [{"W_GT": np.full((3, 2), float(k))}])
    (tmp_path / "CAM_x.pkl").write_bytes(b"junk")  # not a view name: ignored
    assert [p.stem for p in view_files(tmp_path)] == ["CAM_1", "CAM_2", "CAM_10"]
    z = load_zoo(tmp_path)
    assert z.view_names == ["CAM_1", "CAM_2", "CAM_10"]
    np.testing.assert_array_equal(z.W_gt[0, :, 0, 0], [1, 2, 10])
    assert sorted(["a10", "a2", "a1"], key=natural_key) == ["a1", "a2", "a10"]


def _message(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(InputError) as e:
        load_zoo(tmp_path / "nope")
    assert "nope" in _message(e) and "not found" in _message(e)


def test_no_view_files(tmp_path: Path) -> None:
    (tmp_path / "readme.txt").write_text("hi")
    with pytest.raises(InputError) as e:
        load_zoo(tmp_path)
    assert str(tmp_path) in _message(e) and "CAM_" in _message(e)


def test_different_frame_counts(tmp_path: Path) -> None:
    _dump(tmp_path / "CAM_1.pkl", [{"W_GT": np.zeros((3, 2))}] * 4)
    _dump(tmp_path / "CAM_2.pkl", [{"W_GT": np.zeros((3, 2))}] * 3)
    with pytest.raises(InputError) as e:
        load_zoo(tmp_path)
    msg = _message(e)
    assert "CAM_2.pkl" in msg and "different frame counts" in msg and "CAM_1: 4" in msg


def test_joint_count_differs_across_views(tmp_path: Path) -> None:
    _dump(tmp_path / "CAM_1.pkl", [{"W_GT": np.zeros((3, 2))}])
    _dump(tmp_path / "CAM_2.pkl", [{"W_GT": np.zeros((4, 2))}])
    with pytest.raises(InputError) as e:
        load_zoo(tmp_path)
    assert "CAM_2.pkl" in _message(e) and "4 joints" in _message(e)


def test_joint_count_differs_within_a_view(tmp_path: Path) -> None:
    _dump(tmp_path / "CAM_1.pkl", [{"W_GT": np.zeros((3, 2))}, {"W_GT": np.zeros((5, 2))}])
    with pytest.raises(InputError) as e:
        load_zoo(tmp_path)
    assert "CAM_1.pkl" in _message(e) and "frame 1" in _message(e)


def test_joint_count_differs_from_skeleton(tmp_path: Path) -> None:
    _dump(tmp_path / "CAM_1.pkl", [{"W_GT": np.zeros((3, 2))}])
    with pytest.raises(InputError) as e:
        load_zoo(tmp_path, Skeleton.generic(5))
    assert "CAM_1.pkl" in _message(e) and "skeleton has 5" in _message(e)


@pytest.mark.parametrize("payload", [{"W_GT": 1}, (1, 2), [1, 2], [{"W_GT": np.zeros((2, 2))}, "x"]])
def test_non_list_or_non_dict_payload(tmp_path: Path, payload: object) -> None:
    _dump(tmp_path / "CAM_1.pkl", payload)
    with pytest.raises(InputError) as e:
        load_zoo(tmp_path)
    assert "CAM_1.pkl" in _message(e)


def test_non_numeric_array(tmp_path: Path) -> None:
    _dump(tmp_path / "CAM_1.pkl", [{"W_GT": np.zeros((2, 2)), "BBox": "abc"}])
    with pytest.raises(InputError, match=r"CAM_1.pkl: frame 0: 'BBox' is not a numeric array"):
        load_zoo(tmp_path)
    _dump(tmp_path / "CAM_1.pkl", [{"W_GT": np.zeros((2, 2)), "BBox": np.zeros(3)}])
    with pytest.raises(InputError, match=r"frame 0: 'BBox' has shape \(3,\), expected \(4,\)"):
        load_zoo(tmp_path)


def test_corrupt_pickle(tmp_path: Path) -> None:
    (tmp_path / "CAM_1.pkl").write_bytes(pickle.dumps([{"W_GT": np.zeros((2, 2))}])[:-20])
    with pytest.raises(InputError) as e:
        read_view(tmp_path / "CAM_1.pkl")
    assert "CAM_1.pkl" in _message(e) and "pickle" in _message(e)


class _Evil:
    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):  # type: ignore[override]
        return (os.system, (f"touch {self.target}",))


def test_unsafe_pickle_is_refused_and_never_runs(tmp_path: Path) -> None:
    target = tmp_path / "pwned"
    _dump(tmp_path / "CAM_1.pkl", [{"W_GT": np.zeros((2, 2)), "x": _Evil(str(target))}])
    with pytest.raises(UnsafePickleError) as e:
        load_zoo(tmp_path)
    assert "CAM_1.pkl" in _message(e) and "system" in _message(e)
    assert not target.exists()


def test_write_view_is_atomic_and_rejects_non_dicts(tmp_path: Path) -> None:
    path = tmp_path / "CAM_1.pkl"
    write_view(path, [{"W_GT": np.zeros((2, 2))}])
    before = path.read_bytes()
    with pytest.raises(TypeError):
        write_view(path, [{"W_GT": np.zeros((2, 2))}, 3])  # type: ignore[list-item]
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["CAM_1.pkl"]


@pytest.mark.parametrize("name,views,frames,joints", [("Cheetah", 6, 610, 20), ("Monkey", 3, 3309, 13)])
def test_real_data(name: str, views: int, frames: int, joints: int) -> None:
    folder = SHARED / name
    if not folder.is_dir():
        pytest.skip(f"real data not available at {folder}")
    skel = Skeleton.from_dict(json.loads((folder / "skeleton.json").read_text()))
    z = load_zoo(folder, skel)
    assert z.W_gt.shape == (frames, views, joints, 2)
    assert z.view_names == [f"CAM_{k}" for k in range(1, views + 1)]
    assert z.manual.any(0).all()  # every view has labels
    assert "W_MV_Train" in z.frames[0][0]  # raw dicts kept untouched
    assert z.S_gt is not None and z.S_gt.shape == (frames, views, joints, 3)
    if name == "Cheetah":
        assert np.isfinite(z.W_gt).all()
    else:
        assert np.isnan(z.W_gt).any() and np.isfinite(z.W_gt).any()
