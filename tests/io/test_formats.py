"""The import/export dispatch: a format told from the files, the readers' own checks, a writer per name."""

from __future__ import annotations

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.formats import detect_format, read_source, write_format
from mbw.io.interchange import MultiViewKeypoints
from mbw.skeleton import Skeleton


def test_the_format_is_told_from_suffixes_and_folders(tmp_path):
    def files(*names):
        out = [tmp_path / n for n in names]
        for p in out:
            p.write_text("")
        return out

    assert detect_format(files("a.slp", "b.SLP")) == "slp"
    assert detect_format(files("a.nwb")) == "nwb"
    assert detect_format(files("labels.json")) == "coco"
    assert detect_format(files("c1.csv", "c2.h5")) == "dlc"
    with pytest.raises(InputError, match="cannot tell the format"):
        detect_format(files("a.json", "b.json"))  # COCO is one file
    with pytest.raises(InputError, match="nope: not found"):
        detect_format([tmp_path / "nope"])
    with pytest.raises(InputError, match="cannot tell the format"):
        detect_format([tmp_path])  # an empty folder


def test_readers_that_need_more_say_so(tmp_path):
    (tmp_path / "c1.csv").write_text("")
    with pytest.raises(InputError, match="need --videos"):
        read_source([tmp_path / "c1.csv"], "auto")
    (tmp_path / "a.json").write_text("{}")
    with pytest.raises(InputError, match="one COCO file"):
        read_source([tmp_path / "a.json", tmp_path / "c1.csv"], "coco")


def test_csv3d_without_3d_writes_missing_points_and_the_skeleton(tmp_path):
    from mbw.io.csv3d import read_csv3d

    sk = Skeleton(names=("a", "b"), bones=((0, 1),))
    kp = MultiViewKeypoints(view_names=["CAM_1"], W=np.zeros((3, 1, 2, 2)), skeleton=sk)
    written = write_format(kp, "csv3d", tmp_path / "out")
    assert written == [tmp_path / "out" / "points3d.csv", tmp_path / "out" / "skeleton.json"]
    S, names = read_csv3d(written[0])
    assert S.shape == (3, 2, 3) and np.isnan(S).all() and names == ["a", "b"]
    assert Skeleton.load(written[1]).names == sk.names
