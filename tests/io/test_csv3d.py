"""3D keypoints CSV: round trip with missing frames, bad files named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.csv3d import read_csv3d, write_csv3d


def test_round_trip(tmp_path: Path) -> None:
    S = np.random.default_rng(0).normal(size=(5, 3, 3)).astype(np.float32)
    S[2] = np.nan
    write_csv3d(tmp_path / "p.csv", S, ["a", "b", "c"])
    assert (tmp_path / "p.csv").read_text().splitlines()[0] == "frame,a_x,a_y,a_z,b_x,b_y,b_z,c_x,c_y,c_z"
    back, names = read_csv3d(tmp_path / "p.csv")
    np.testing.assert_array_equal(back, S)
    assert names == ["a", "b", "c"]


def test_bad_files(tmp_path: Path) -> None:
    (tmp_path / "x.csv").write_text("frame,a_x,a_y\n")
    with pytest.raises(InputError, match="x.csv: not a 3D keypoint CSV"):
        read_csv3d(tmp_path / "x.csv")
    (tmp_path / "y.csv").write_text("frame,a_x,a_y,a_z\n0,1,2,zz\n")
    with pytest.raises(InputError, match="y.csv: row 2: a cell is not a number"):
        read_csv3d(tmp_path / "y.csv")
