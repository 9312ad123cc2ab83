"""Lightning Pose multi-view projects: CollectedData_<view>.csv per view, videos by view name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.io.dlc import write_dlc_csv
from mbw.io.lightning_pose import is_lightning_pose_project, read_lightning_pose

from .conftest import make_keypoints


def _project(tmp_path: Path, sessions: int = 1) -> tuple[Path, object]:
    kp = make_keypoints()
    proj = tmp_path / "lp"
    (proj / "videos").mkdir(parents=True)
    names = list(kp.skeleton.names)
    for k, view in enumerate(["top", "bot"]):
        (proj / "videos" / f"sess1_{view}.mp4").write_bytes(b"")
        rows = np.flatnonzero(kp.manual[:, k])
        index = [f"labeled-data/sess{1 + (j % sessions)}_{view}/img{r:08d}.png" for j, r in enumerate(rows)]
        write_dlc_csv(proj / f"CollectedData_{view}.csv", kp.W[rows, k], None, names, index=index)
    return proj, kp


def test_views_labels_and_videos(tmp_path: Path) -> None:
    proj, kp = _project(tmp_path)
    assert is_lightning_pose_project(proj)
    back = read_lightning_pose(proj)
    assert back.view_names == ["bot", "top"]  # natural order of the CSV names
    assert [p.name for p in back.videos] == ["sess1_bot.mp4", "sess1_top.mp4"]
    np.testing.assert_array_equal(back.W[[1, 7]][:, [1, 0]], kp.W[[1, 7]])
    assert back.manual[[1, 7]].all() and back.manual.sum() == 4
    assert back.skeleton.pairs == ((1, 2),)  # left_ear/right_ear


def test_several_sessions_and_a_missing_video_are_refused(tmp_path: Path) -> None:
    proj, _ = _project(tmp_path, sessions=2)
    with pytest.raises(InputError, match=r"CollectedData_bot.csv: labels from 2 sessions"):
        read_lightning_pose(proj)
    proj, _ = _project(tmp_path / "b")
    (proj / "videos" / "sess1_top.mp4").unlink()
    with pytest.raises(InputError, match=r"videos: view top: expected one video"):
        read_lightning_pose(proj)
