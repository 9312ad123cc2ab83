"""NWB pose files (pynwb + ndx-pose): round trip of 2D, likelihood, 3D and skeleton; bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ndx_pose")

from mbw.errors import InputError  # noqa: E402
from mbw.io.nwb import read_nwb_pose, write_nwb  # noqa: E402

from .conftest import assert_same_labels, make_keypoints  # noqa: E402


def test_round_trip(tmp_path: Path) -> None:
    kp = make_keypoints()
    write_nwb(kp, tmp_path / "x.nwb", rate=25.0)
    back = read_nwb_pose(tmp_path / "x.nwb")
    assert back.view_names == ["top", "side"]
    assert_same_labels(kp, back, manual=False)  # NWB pose series carry no manual flag
    np.testing.assert_array_equal(back.S, kp.S)
    assert back.skeleton.bones == kp.skeleton.bones
    import pynwb

    with pynwb.NWBHDF5IO(str(tmp_path / "x.nwb"), "r", load_namespaces=True) as io:
        series = io.read().processing["behavior"]["top"].pose_estimation_series["nose"]
        np.testing.assert_allclose(series.timestamps[:3], [0, 0.04, 0.08])


def test_bad_files(tmp_path: Path) -> None:
    write_nwb(make_keypoints(), tmp_path / "x.nwb")
    data = (tmp_path / "x.nwb").read_bytes()
    (tmp_path / "cut.nwb").write_bytes(data[: len(data) // 3])
    (tmp_path / "txt.nwb").write_text("hello")
    for name in ("cut.nwb", "txt.nwb", "none.nwb"):
        with pytest.raises(InputError) as e:
            read_nwb_pose(tmp_path / name)
        assert name in str(e.value) and "\n" not in str(e.value)
