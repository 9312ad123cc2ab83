"""The run's detector as the proposer of views not known yet: run once per frame on its views,
cropped at the run's boxes, through the restricted checkpoint loader."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from mbw.errors import InputError
from mbw.inference import predict_keypoints
from mbw.label.detections import DetectorProposals
from mbw.models.detector import load_detector
from mbw.sequence import MultiViewSequence
from mbw.skeleton import Skeleton


@pytest.fixture(scope="module")
def ckpt(scene, tmp_path_factory, detector_checkpoint):
    sc, _ = scene
    return detector_checkpoint(tmp_path_factory.mktemp("run") / "detector.ckpt", sc.skeleton)


def test_proposals_are_the_detector_on_that_frame_once(scene, ckpt) -> None:
    sc, folder = scene
    seq = MultiViewSequence.from_folder(folder / "images")
    box = np.asarray(sc.box, np.float32).copy()
    box[5, 1] = np.nan  # no box for this sample: the whole image
    det = DetectorProposals.from_run(ckpt.parent, seq, sc.skeleton, box, threading.Lock())
    assert det is not None
    futures = [det.prefetch(5) for _ in range(3)]  # asked three times while running: one detection
    W = det.get(5)
    assert all(f is futures[0] for f in futures) and list(det.seconds) == [5]
    assert W.shape == (2, sc.num_joints, 2) and np.isfinite(W).all()
    expect, _ = predict_keypoints(load_detector(ckpt), seq, np.array([[5, 0], [5, 1]]), box, progress=False)
    np.testing.assert_allclose(W, expect[5], atol=1e-4)
    # the crop follows the run's box: view 0's keypoints lie in its (square, padded) crop
    x0, y0, x1, y1 = box[5, 0]
    side = max(x1 - x0, y1 - y0) * 1.3 + 2  # the crop's margin: 15% a side
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    assert (np.abs(W[0] - [cx, cy]) <= side / 2).all()
    det.get(7)
    assert sorted(det.seconds) == [5, 7]
    det.close()


def test_no_checkpoint_or_another_skeleton(scene, ckpt, tmp_path) -> None:
    sc, folder = scene
    seq = MultiViewSequence.from_folder(folder / "images")
    assert DetectorProposals.from_run(tmp_path, seq, sc.skeleton) is None
    other = Skeleton.generic(sc.num_joints)
    with pytest.raises(InputError, match="another skeleton"):
        DetectorProposals.from_run(ckpt.parent, seq, other)
