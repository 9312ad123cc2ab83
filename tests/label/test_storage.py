"""LabelStore: each edit is written at once (all views, atomically), the previous files are kept
under annot/.history, a stale version is refused (409) and bad edits write nothing."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.io.zoo import load_zoo
from mbw.label.storage import BadEdit, LabelStore, VersionConflict, frame_version
from mbw.skeleton import Skeleton

SIZES = [(160, 120), (160, 120)]


def store(root, **kw) -> LabelStore:
    return LabelStore(root, ["CAM_1", "CAM_2"], 40, SIZES, **kw)


def points(P: int = 20, x: float = 50.0) -> np.ndarray:
    W = np.full((2, P, 2), np.nan)
    W[0, :3] = [[x, 40], [x + 5, 42], [x + 10, 44]]
    W[1, 0] = [80, 60]
    return W


def test_put_saves_at_once_and_reloads(root) -> None:
    s = store(root)
    W0, v0 = s.get(7)
    assert np.isnan(W0).all() and v0 == frame_version(W0)
    v1 = s.put(7, points(), v0)
    assert v1 != v0
    zoo = load_zoo(root / "annot")
    np.testing.assert_allclose(zoo.W_gt[7], points(), equal_nan=True)
    assert np.isnan(zoo.W_gt[np.arange(40) != 7]).all()
    again = store(root)  # a restarted server sees the same labels and version
    assert again.get(7)[1] == v1 and again.labeled_frames() == [7]


def test_history_keeps_previous_versions(root) -> None:
    s = store(root, history_keep=2)
    v = s.get(3)[1]
    for k in range(5):
        v = s.put(3, points(x=50.0 + k), v)
    hist = root / "annot" / ".history"
    edits = sorted(hist.glob("edit-*"))
    assert len(edits) == 2  # pruned to the newest two
    assert load_zoo(edits[-1]).W_gt[3, 0, 0, 0] == 53.0  # the version before the last edit
    assert load_zoo(root / "annot").W_gt[3, 0, 0, 0] == 54.0
    (session,) = hist.glob("session-*")  # as the files were when this store started writing
    assert load_zoo(session).W_gt[3, 0, 0, 0] == 50.0
    again = store(root, history_keep=2)  # a new session keeps its own starting point
    again.put(3, points(x=70.0), again.get(3)[1])
    assert len(list(hist.glob("session-*"))) == 2


def test_stale_version_is_refused_and_nothing_written(root) -> None:
    a, b = store(root), store(root)  # two tabs (or two servers) on one recording
    v = a.get(5)[1]
    a.put(5, points(x=30.0), v)
    before = (root / "annot" / "CAM_1.pkl").read_bytes()
    with pytest.raises(VersionConflict):
        b.put(5, points(x=90.0), v)  # b's frame was changed on disk since it read it
    assert (root / "annot" / "CAM_1.pkl").read_bytes() == before
    assert b.get(5)[0][0, 0, 0] == 30.0  # and b now reads a's edit


@pytest.mark.parametrize(
    "bad",
    [np.zeros((2, 19, 2)), np.full((2, 20, 2), 500.0), np.array([[[1.0, np.nan]] * 20] * 2),
     np.full((2, 20, 2), np.inf)],
    ids=["joint count", "outside image", "half point", "infinite"],
)
def test_bad_edit_writes_nothing(root, bad) -> None:
    s = store(root)
    with pytest.raises(BadEdit):
        s.put(0, bad, s.get(0)[1])
    assert not (root / "annot").exists()
    with pytest.raises(BadEdit):
        s.get(40)


def test_other_keys_of_existing_files_are_kept(scene, root) -> None:
    import shutil

    shutil.copytree(scene[1] / "annot", root / "annot")
    s = store(root)
    manual = s.labeled_frames()
    assert manual  # the scene's manual frames
    s.put(1, points(), s.get(1)[1])
    zoo = load_zoo(root / "annot")
    assert zoo.bbox is not None and np.isfinite(zoo.bbox[manual[0]]).all()
    assert sorted(s.labeled_frames()) == sorted({1, *manual})


def test_skeleton_defined_in_the_app(root) -> None:
    (root / "skeleton.json").unlink()
    s = store(root)
    assert s.skeleton is None and s.get(0)[0] is None
    with pytest.raises(BadEdit):
        s.put(0, points(3), "none")
    s.set_skeleton(Skeleton(names=("a", "b", "c"), bones=((0, 1),)))
    assert Skeleton.load(root / "skeleton.json").names == ("a", "b", "c")
    s.put(0, points(3), s.get(0)[1])
    with pytest.raises(BadEdit, match="3 joints"):
        s.set_skeleton(Skeleton(names=("a", "b")))
    s.set_skeleton(Skeleton(names=("nose", "b", "c"), pairs=((1, 2),)))  # renaming is fine
    assert store(root).skeleton.names[0] == "nose"


def test_selection(root) -> None:
    s = store(root)
    assert s.selection() is None
    assert s.set_selection([9, 2, 9]) == [2, 9]
    assert store(root).selection() == [2, 9]
    with pytest.raises(BadEdit):
        s.set_selection([40])
