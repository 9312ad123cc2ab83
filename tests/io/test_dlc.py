"""Tests for DeepLabCut CSV reading/writing (mbw.io.dlc)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.dlc import read_dlc_csv, read_dlc_views, write_dlc_csv
from mbw.skeleton import Skeleton

PARTS = ["nose", "left_ear", "right_ear"]


def _data(n: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    W = rng.uniform(0, 640, (n, 3, 2)).astype(np.float32)
    lik = rng.uniform(size=(n, 3)).astype(np.float32)
    W[2, 1] = np.nan
    lik[2, 1] = np.nan
    return W, lik


def test_round_trip(tmp_path: Path) -> None:
    W, lik = _data()
    path = tmp_path / "CAM_1.csv"
    write_dlc_csv(path, W, lik, PARTS, scorer="DLC_test", index=[f"img{i}.png" for i in range(6)])
    lines = path.read_text().splitlines()
    assert lines[0].startswith("scorer,DLC_test,DLC_test")
    assert lines[1].startswith("bodyparts,nose,nose,nose,left_ear")
    assert lines[2].startswith("coords,x,y,likelihood,x,y,likelihood")
    W2, lik2, parts, index = read_dlc_csv(path)
    np.testing.assert_array_equal(W2, W)  # exact, NaNs included
    np.testing.assert_array_equal(lik2, lik)
    assert parts == PARTS and index == [f"img{i}.png" for i in range(6)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["CAM_1.csv"]  # no temp files left


def test_pcutoff_and_default_likelihood(tmp_path: Path) -> None:
    W, lik = _data()
    path = tmp_path / "v.csv"
    write_dlc_csv(path, W, lik, PARTS)
    W2, _, _, index = read_dlc_csv(path, pcutoff=0.5)
    assert index == [str(i) for i in range(6)]
    np.testing.assert_array_equal(np.isnan(W2[..., 0]), ~(lik >= 0.5))
    write_dlc_csv(path, W, None, PARTS)
    _, lik3, _, _ = read_dlc_csv(path)
    np.testing.assert_array_equal(lik3, np.where(np.isfinite(W[..., 0]), 1.0, np.nan))


def test_collected_data_layout_without_likelihood(tmp_path: Path) -> None:
    """DeepLabCut >= 2.2 CollectedData: three index columns, only x and y, empty = missing."""
    path = tmp_path / "CollectedData_me.csv"
    path.write_text(
        "scorer,,,me,me,me,me\n"
        "bodyparts,,,nose,nose,tail,tail\n"
        "coords,,,x,y,x,y\n"
        "labeled-data,vid1,img000.png,10.5,20,,\n"
        "labeled-data,vid1,img001.png,11,21,30,40\n"
    )
    W, lik, parts, index = read_dlc_csv(path)
    assert parts == ["nose", "tail"]
    assert index == ["labeled-data/vid1/img000.png", "labeled-data/vid1/img001.png"]
    np.testing.assert_array_equal(W[0, 0], [10.5, 20])
    assert np.isnan(W[0, 1]).all() and np.isnan(lik[0, 1]) and lik[1, 1] == 1


def test_multi_animal_file_is_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "ma.csv"
    path.write_text(
        "scorer,s,s,s,s\nindividuals,a1,a1,a2,a2\nbodyparts,nose,nose,nose,nose\ncoords,x,y,x,y\n0,1,2,3,4\n"
    )
    with pytest.raises(InputError, match=r"ma.csv: multi-animal DeepLabCut file \(individuals a1, a2\)"):
        read_dlc_csv(path)
    # one individual (a multi-animal project with a single animal) reads as that animal
    path.write_text("scorer,s,s\nindividuals,a1,a1\nbodyparts,nose,nose\ncoords,x,y\n0,1,2\n")
    W, _, parts, _ = read_dlc_csv(path)
    assert parts == ["a1/nose"] and W.shape == (1, 1, 2)


def test_h5_round_trip_and_damaged_h5(tmp_path: Path) -> None:
    pytest.importorskip("tables")
    from mbw.io.dlc import write_dlc_h5

    W, lik = _data()
    index = [f"labeled-data/cam1/img{i:04d}.png" for i in range(len(W))]
    write_dlc_h5(tmp_path / "v.h5", W, lik, PARTS, index=index)
    write_dlc_csv(tmp_path / "v.csv", W, lik, PARTS, index=index)
    a, b = read_dlc_csv(tmp_path / "v.h5"), read_dlc_csv(tmp_path / "v.csv")
    for x, y in zip(a[:2], b[:2], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[2:] == b[2:] == (PARTS, index)
    data = (tmp_path / "v.h5").read_bytes()
    (tmp_path / "cut.h5").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"cut.h5: not a readable DeepLabCut .h5"):
        read_dlc_csv(tmp_path / "cut.h5")
    (tmp_path / "text.h5").write_text("scorer,a\n")
    with pytest.raises(InputError, match=r"text.h5: "):
        read_dlc_csv(tmp_path / "text.h5")


def test_skeleton_count_and_reorder(tmp_path: Path) -> None:
    W, lik = _data()
    path = tmp_path / "v.csv"
    write_dlc_csv(path, W, lik, PARTS)
    skel = Skeleton(names=("right_ear", "nose", "left_ear"))
    W2, lik2, parts, _ = read_dlc_csv(path, skel)
    assert parts == list(skel.names)
    np.testing.assert_array_equal(W2, W[:, [2, 0, 1]])
    with pytest.raises(InputError, match=r"v.csv: has 3 bodyparts but the skeleton has 4$"):
        read_dlc_csv(path, Skeleton.generic(4))


def test_views(tmp_path: Path) -> None:
    W, lik = _data()
    write_dlc_csv(tmp_path / "a.csv", W, lik, PARTS)
    write_dlc_csv(tmp_path / "b.csv", W[:, ::-1], lik[:, ::-1], PARTS[::-1])  # other column order
    Wv, likv, parts = read_dlc_views([tmp_path / "a.csv", tmp_path / "b.csv"])
    assert Wv.shape == (6, 2, 3, 2) and likv.shape == (6, 2, 3) and parts == PARTS
    np.testing.assert_array_equal(Wv[:, 1], W)
    write_dlc_csv(tmp_path / "c.csv", W[:4], lik[:4], PARTS)
    with pytest.raises(InputError, match="c.csv: has 4 frames but a.csv has 6"):
        read_dlc_views([tmp_path / "a.csv", tmp_path / "c.csv"])


@pytest.mark.parametrize(
    "text,problem",
    [
        ("frame,x,y\n0,1,2\n", "header row 'scorer' missing"),
        ("scorer,s,s\nbodyparts,a,a\n0,1,2\n", "header row 'coords' missing"),
        ("scorer,s,s\nbodyparts,a,a\ncoords,u,v\n0,1,2\n", "no x/y/likelihood"),
        ("scorer,s,s\nbodyparts,a,a\ncoords,x,z\n0,1,2\n", "coords 'z'"),
        ("scorer,s,s\nbodyparts,a,a\ncoords,x,likelihood\n0,1,2\n", "lacks an x or y"),
        ("scorer,s,s\nbodyparts,a\ncoords,x,y\n0,1,2\n", "different lengths"),
        ("scorer,s,s\nbodyparts,a,a\ncoords,x,y\n0,1,abc\n", "row 4, column 3: 'abc' is not a number"),
    ],
)
def test_malformed(tmp_path: Path, text: str, problem: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        read_dlc_csv(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(path)) and problem in msg


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="file not found"):
        read_dlc_csv(tmp_path / "none.csv")


def test_h5_that_crashes_pytables_is_an_input_error(tmp_path: Path) -> None:
    """A damaged DeepLabCut .h5 on which PyTables 3.11 segfaults (found by the fuzz test): the read
    runs in a child process, so mbw gives one line naming the file instead of dying."""
    pytest.importorskip("tables")
    path = tmp_path / "CollectedData_me.h5"
    path.write_bytes((Path(__file__).parent / "data" / "dlc_crashes_pytables.h5").read_bytes())
    with pytest.raises(InputError) as e:
        read_dlc_csv(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)
