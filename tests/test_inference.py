"""A detector over a sequence: top-k hypotheses per joint, the crop and its mirror image kept apart."""

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from mbw.inference import predict_hypotheses, predict_keypoints
from mbw.models.detector import KeypointDetector
from mbw.sequence import MultiViewSequence
from mbw.skeleton import Skeleton

SKELETON = Skeleton(names=("nose", "left_ear", "right_ear"), bones=((0, 1), (0, 2)), pairs=((1, 2),))
TINY = dict(backbone="hrnet_tiny_w8", input_size=64, heatmap_size=16, sigma=1.0)


class ColourPeaks(KeypointDetector):
    """A 'detector' whose heatmap of joint j is colour channel j of the crop (pooled to the
    heatmap size): its peaks are where the picture's blobs of that colour are."""

    def forward(self, images: Tensor) -> Tensor:
        return F.avg_pool2d(images, self.hp.input_size // self.hp.heatmap_size)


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
    return MultiViewSequence.from_arrays(frames), pts[None], second


def test_top_k_peaks_in_image_pixels_and_mirror_pass_swaps_twins():
    seq, W, second = blobs()
    model = ColourPeaks.from_skeleton(SKELETON, **TINY)
    samples = np.array([[0, 0], [0, 1]])
    box = np.full((1, 2, 4), np.nan)
    hyp = predict_hypotheses(model, seq, samples, box, k=2, batch_size=1, progress=False)
    assert hyp.xy.shape == (1, 2, 3, 2, 2) and hyp.value.shape == (1, 2, 3, 2)
    assert np.abs(hyp.xy[..., 0, :] - W).max() < 2.0  # the first peak of each joint is its blob
    assert np.abs(hyp.xy[0, :, 0, 1] - second).max() < 2.0  # the dimmer red blob is joint 0's second peak
    assert (hyp.value[0, :, 0, 0] > hyp.value[0, :, 0, 1]).all()
    # the mirrored pass sees the same blobs, but names the left ear's blob the right ear's
    assert hyp.xy_flip is not None and hyp.value_flip is not None
    assert np.abs(hyp.xy_flip[..., 0, :] - W[:, :, [0, 2, 1]]).max() < 2.0
    # predict_keypoints (no flip test here) gives the first peak and its value
    pred, conf = predict_keypoints(model, seq, samples, box, batch_size=2, progress=False)
    assert np.allclose(pred, hyp.xy[..., 0, :], atol=1e-3) and np.allclose(conf, hyp.value[..., 0], atol=1e-4)


def test_no_mirror_pass_without_pairs_and_unpredicted_samples_stay_missing():
    seq, W, _ = blobs()
    sk = Skeleton(names=SKELETON.names, bones=SKELETON.bones)
    model = ColourPeaks.from_skeleton(sk, **TINY)
    model.train()
    hyp = predict_hypotheses(model, seq, np.array([[0, 1]]), np.full((1, 2, 4), np.nan), k=3, progress=False)
    assert hyp.xy_flip is None and hyp.value_flip is None
    assert np.isnan(hyp.xy[0, 0]).all() and np.isnan(hyp.value[0, 0]).all()
    assert np.abs(hyp.xy[0, 1, :, 0] - W[0, 1]).max() < 2.0
    assert model.training  # the mode is restored
    assert torch.is_grad_enabled()
