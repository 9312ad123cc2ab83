"""A detector over a sequence: keypoints in image pixels, their heatmap peak, the model's mode kept."""

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from mbw.codecs.heatmaps import HeatmapCodec
from mbw.inference import predict_keypoints
from mbw.io.frames import ArraySource
from mbw.models.detector import KeypointDetector
from mbw.sequence import MultiViewSequence
from mbw.skeleton import Skeleton

SKELETON = Skeleton(names=("nose", "left_ear", "right_ear"), bones=((0, 1), (0, 2)), pairs=((1, 2),))
TINY = dict(backbone="hrnet_tiny_w8", codec=HeatmapCodec(64, 16, 1.0))


class ColourPeaks(KeypointDetector):
    """A 'detector' whose heatmap of joint j is colour channel j of the crop (pooled to the
    heatmap size): its peaks are where the picture's blobs of that colour are."""

    def forward(self, images: Tensor) -> Tensor:
        return F.avg_pool2d(images, self.codec.input_size // self.codec.heatmap_size)


def blobs(size=(96, 80)):
    """One frame, two views: a Gaussian blob per joint in its colour, plus a dimmer second red blob."""
    w, h = size
    yy, xx = np.mgrid[:h, :w].astype(np.float32)
    pts = np.array([[[20, 18], [70, 25], [45, 60]], [[75, 60], [25, 55], [50, 15]]], np.float32)  # (V, P, 2)
    second = np.array([[72, 64], [18, 20]], np.float32)  # (V, 2): joint 0's weaker blob
    frames = []
    for v in range(2):
        img = np.zeros((h, w, 3), np.float32)
        for j, (x, y) in enumerate(pts[v]):
            img[..., j] += 250 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 5.0**2))
        x, y = second[v]
        img[..., 0] += 150 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 5.0**2))
        frames.append([img.clip(0, 255).astype(np.uint8)])
    return MultiViewSequence([ArraySource(f) for f in frames]), pts[None], second


def test_keypoints_in_image_pixels_with_their_peak_and_the_mode_restored():
    seq, W, _ = blobs()
    model = ColourPeaks.from_skeleton(SKELETON, **TINY)
    model.train()
    box = np.full((1, 2, 4), np.nan)
    pred, conf = predict_keypoints(model, seq, np.array([[0, 0], [0, 1]]), box, batch_size=1, progress=False)
    assert pred.shape == (1, 2, 3, 2) and conf.shape == (1, 2, 3)
    assert np.abs(pred - W).max() < 2.0  # each joint on its blob, not on the dimmer second red blob
    assert ((conf > 0.5) & (conf <= 1.0)).all()
    assert model.training and torch.is_grad_enabled()  # the mode is restored


def test_unpredicted_samples_stay_missing_and_no_samples_predict_nothing():
    seq, W, _ = blobs()
    model = ColourPeaks.from_skeleton(SKELETON, **TINY)
    box = np.full((1, 2, 4), np.nan)
    pred, conf = predict_keypoints(model, seq, np.array([[0, 1]]), box, batch_size=2, progress=False)
    assert np.isnan(pred[0, 0]).all() and np.isnan(conf[0, 0]).all()
    assert np.abs(pred[0, 1] - W[0, 1]).max() < 2.0
    pred, conf = predict_keypoints(model, seq, np.zeros((0, 2), int), box, progress=False)
    assert np.isnan(pred).all() and np.isnan(conf).all()
