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
    with pytest.raises(InputError, match=r"videos: view top: no video named sess1_top\.\* .* give --videos"):
        read_lightning_pose(proj)


def _video_project(tmp_path: Path) -> tuple[Path, list[Path], list[Path]]:
    """A project whose labeled frames are stored as PNGs taken from its videos
    ``example_<view>.mp4``, and two other videos of the same views ``test_vid_<view>.mp4``."""
    from mbw.io.frames import open_source
    from mbw.io.video import write_video

    kp = make_keypoints()
    proj = tmp_path / "lp"
    (proj / "videos").mkdir(parents=True)
    yy, xx = np.mgrid[:48, :64]
    right, other = [], []
    for k, view in enumerate(["top", "bot"]):
        def frames(phase: int) -> list[np.ndarray]:
            return [np.repeat((((xx + 3 * i + phase) % 32) * 6 + (yy // 8) * 10).astype(np.uint8)[..., None], 3, -1)
                    for i in range(12)]
        right.append(write_video(proj / "videos" / f"example_{view}.mp4", frames(11 * k), fps=30))
        other.append(write_video(tmp_path / f"test_vid_{view}.mp4", frames(11 * k + 16), fps=30))
        rows = np.flatnonzero(kp.manual[:, k])
        folder = proj / "labeled-data" / f"example_{view}"
        folder.mkdir(parents=True)
        src = open_source(right[-1])
        import cv2

        for r in rows:
            cv2.imwrite(str(folder / f"img{r:08d}.png"), cv2.cvtColor(src[int(r)], cv2.COLOR_RGB2BGR))
        write_dlc_csv(proj / f"CollectedData_{view}.csv", kp.W[rows, k], None, list(kp.skeleton.names),
                      index=[f"labeled-data/example_{view}/img{r:08d}.png" for r in rows])
    return proj, right, other


def test_stored_frames_are_checked_against_the_video(tmp_path: Path) -> None:
    proj, right, other = _video_project(tmp_path)
    back = read_lightning_pose(proj)  # videos named exactly as the labeled-data folders
    assert [p.name for p in back.videos] == ["example_bot.mp4", "example_top.mp4"]
    # no video named after the session: no guess from a name that merely contains the view name
    for p in right:
        p.rename(proj / "videos" / ("test_vid_" + p.name.split("_")[1]))
    with pytest.raises(InputError, match=r"view bot: no video named example_bot\.\*.*--videos \(one per view: bot"):
        read_lightning_pose(proj)
    # the other recording's videos, given explicitly: the stored frames show other images
    with pytest.raises(InputError) as e:
        read_lightning_pose(proj, videos=[other[1], other[0]])
    msg = str(e.value)
    assert "labeled-data/example_bot/img00000001.png: does not show frame 1 of " in msg
    assert "test_vid_bot.mp4 (mean grey difference " in msg and "\n" not in msg
    assert float(msg.split("mean grey difference ")[1].split(",")[0]) > 6
    # the right videos, given explicitly (in view order) under other names
    renamed = [proj / "videos" / "test_vid_bot.mp4", proj / "videos" / "test_vid_top.mp4"]
    back = read_lightning_pose(proj, videos=renamed)
    assert back.videos == renamed
    with pytest.raises(InputError, match=r"does not show frame 1 of .*test_vid_top.mp4"):
        read_lightning_pose(proj, videos=renamed[::-1])  # views swapped
