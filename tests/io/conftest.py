"""Fixtures for the format readers and writers: a small multi-view keypoint set with gaps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mbw.io.interchange import MultiViewKeypoints
from mbw.skeleton import Skeleton


def make_keypoints(videos: list[Path | None] | None = None, n: int = 12, seed: int = 0) -> MultiViewKeypoints:
    """2 views x ``n`` frames x 4 joints: some joints and whole samples missing, manual labels on
    frames 1 and 7 (likelihood 1), predictions with likelihoods in (0, 1) elsewhere, 3D per frame."""
    rng = np.random.default_rng(seed)
    W = rng.uniform(1, 60, (n, 2, 4, 2)).astype(np.float32)
    W[3, 1, 2] = np.nan
    W[5, 0] = np.nan
    lik = rng.uniform(0.05, 0.95, (n, 2, 4)).astype(np.float32)
    manual = np.zeros((n, 2), bool)
    manual[[1, 7]] = True
    lik[manual] = 1.0
    lik[~np.isfinite(W).all(-1)] = np.nan
    S = rng.normal(size=(n, 4, 3)).astype(np.float32)
    S[4] = np.nan
    skel = Skeleton(names=("nose", "left_ear", "right_ear", "tail"), bones=((0, 1), (0, 2), (0, 3)),
                    pairs=((1, 2),))
    return MultiViewKeypoints(view_names=["top", "side"], W=W, skeleton=skel, manual=manual, likelihood=lik,
                              videos=videos or [None, None], S=S)


def assert_same_labels(a: MultiViewKeypoints, b: MultiViewKeypoints, manual: bool = True) -> None:
    """Positions, likelihoods, skeleton names (and manual flags) agree, up to trailing empty frames."""
    n = max(a.num_frames, b.num_frames)

    def pad(x: np.ndarray, fill=np.nan) -> np.ndarray:
        return np.concatenate([x, np.full((n - len(x), *x.shape[1:]), fill, x.dtype)])

    np.testing.assert_array_equal(pad(a.W), pad(b.W))
    np.testing.assert_allclose(pad(a.likelihood), pad(b.likelihood), rtol=1e-6, atol=1e-7)
    assert list(a.skeleton.names) == list(b.skeleton.names)
    if manual:
        np.testing.assert_array_equal(pad(a.manual, False), pad(b.manual, False))


@pytest.fixture
def keypoints() -> MultiViewKeypoints:
    return make_keypoints()


def frame_folders(root: Path, names: list[str], n: int = 12, size: tuple[int, int] = (64, 64)) -> list[Path]:
    """One folder of ``n`` grey PNG frames per view name under ``root``."""
    import cv2

    out = []
    for name in names:
        d = root / name
        d.mkdir(parents=True)
        for i in range(n):
            cv2.imwrite(str(d / f"img{i:03d}.png"), np.full((size[1], size[0], 3), 10 * i % 255, np.uint8))
        out.append(d)
    return out


def dlc_network_output(path: Path, W: np.ndarray, lik: np.ndarray, bodyparts: list[str],
                       scorer: str = "DLC_resnet50_walkJan1shuffle1_1000") -> Path:
    """A DeepLabCut network output as ``deeplabcut.analyze_videos`` writes it: a pandas table with
    MultiIndex columns (scorer, bodyparts, coords = x, y, likelihood), one row per video frame,
    saved to ``.h5`` (key ``df_with_missing``, table format) or ``.csv`` by the suffix."""
    import pandas as pd

    n, p, _ = W.shape
    columns = pd.MultiIndex.from_product([[scorer], bodyparts, ["x", "y", "likelihood"]],
                                         names=["scorer", "bodyparts", "coords"])
    df = pd.DataFrame(np.stack([W[..., 0], W[..., 1], lik], -1).reshape(n, 3 * p), columns=columns)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".h5":
        df.to_hdf(path, key="df_with_missing", format="table", mode="w")
    else:
        df.to_csv(path)
    return path


def dlc_collected_data(path: Path, W: np.ndarray, frames: list[int], bodyparts: list[str], scorer: str,
                       video: str) -> Path:
    """Human labels as DeepLabCut >= 2.2 writes ``CollectedData_<scorer>.csv``: x, y per bodypart
    (no likelihood) and the image path split over three index columns."""
    import pandas as pd

    columns = pd.MultiIndex.from_product([[scorer], bodyparts, ["x", "y"]], names=["scorer", "bodyparts", "coords"])
    index = pd.MultiIndex.from_tuples([("labeled-data", video, f"img{f:03d}.png") for f in frames])
    df = pd.DataFrame(W.reshape(len(frames), -1), columns=columns, index=index)
    path.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(path)
    return path


def slp_package(tmp_path: Path, frames=((3, 7), (3, 7)),
                views=("cam1", "cam2")) -> tuple[Path, list[Path], list[list[np.ndarray]]]:
    """A .pkg.slp with the labeled frames' images embedded (as SLEAP exports a training package)."""
    import sleap_io as sio

    from mbw.io.video import write_video

    sk = sio.Skeleton(nodes=["a", "b"])
    (tmp_path / "rec").mkdir()
    paths, images, vids, lfs = [], [], [], []
    for k, name in enumerate(views):
        imgs = [np.full((16, 24, 3), 20 * i + 5 * k, np.uint8) for i in range(10)]
        paths.append(write_video(tmp_path / "rec" / f"{name}.mp4", imgs, fps=30))
        images.append(imgs)
        vids.append(sio.Video(filename=str(paths[-1])))
        for f in frames[k]:
            xy = np.array([[1.0 + f, 2.0 + k], [3.0, 4.0]])
            inst = sio.Instance.from_numpy(xy, skeleton=sk)
            lfs.append(sio.LabeledFrame(video=vids[-1], frame_idx=f, instances=[inst]))
    sio.save_slp(sio.Labels(labeled_frames=lfs, videos=vids, skeletons=[sk]), str(tmp_path / "train.pkg.slp"),
                 embed="user")
    return tmp_path / "train.pkg.slp", paths, images
