"""The heatmap codec: its checks, sub-pixel exact round trip, missing joints, coordinate maps."""

import dataclasses

import numpy as np
import pytest
import torch

from mbw.codecs.heatmaps import HeatmapCodec, decode_heatmaps, gaussian_heatmaps
from mbw.errors import ConfigError


def test_round_trip_is_subpixel_exact():
    rng = np.random.default_rng(0)
    kp = torch.from_numpy(rng.uniform(1.0, 30.0, (5, 7, 2))).float()  # (B, P, 2) inside a 32 map
    for sigma in (1.0, 1.5, 2.0, 3.0):
        hm = gaussian_heatmaps(kp, (32, 32), sigma)
        assert hm.shape == (5, 7, 32, 32)
        xy, conf = decode_heatmaps(hm)
        assert torch.allclose(xy, kp, atol=2e-3), (xy - kp).abs().max()
        assert torch.allclose(conf, torch.ones_like(conf), atol=1e-3)  # the fitted peak, not the pixel


def test_non_square_maps_and_offsets_in_both_directions():
    kp = torch.tensor([[[3.2, 9.8], [17.75, 1.4], [10.0, 5.0]]])  # (1, 3, 2)
    xy, _ = decode_heatmaps(gaussian_heatmaps(kp, (12, 20), 1.2))
    assert torch.allclose(xy, kp, atol=2e-3)


def test_missing_joint_gives_empty_map_and_zero_confidence():
    kp = torch.tensor([[4.0, 4.0], [float("nan"), float("nan")]])
    hm = gaussian_heatmaps(kp, (16, 16), 2.0)
    assert hm[0].max() == 1.0 and hm[1].abs().max() == 0.0
    _, conf = decode_heatmaps(hm)
    assert conf[1] == 0.0


def test_decoding_a_noisy_map_stays_near_the_peak():
    hm = torch.zeros(1, 16, 16)
    hm[0, 5, 7] = 0.9
    hm[0, 5, 8] = -0.2  # a non-positive neighbour: the offset is bounded
    xy, conf = decode_heatmaps(hm)
    assert abs(xy[0, 0] - 7) <= 0.5 and xy[0, 1] == 5 and abs(conf[0] - 0.9) < 1e-6


def test_crop_and_heatmap_coordinates_invert_each_other():
    codec = HeatmapCodec(128, 32)
    xy = torch.tensor([[0.0, 0.0], [127.0, 63.5], [-0.5, 12.25]])
    assert torch.allclose(codec.to_crop(codec.to_heatmap(xy)), xy)
    # pixel edges line up: crop edge -0.5 is heatmap edge -0.5
    assert torch.allclose(codec.to_heatmap(torch.tensor([-0.5, 127.5])), torch.tensor([-0.5, 31.5]))
    # a stride that is not an integer maps the edges the same way
    assert torch.allclose(HeatmapCodec(100, 30).to_heatmap(torch.tensor([-0.5, 99.5])), torch.tensor([-0.5, 29.5]))


def test_encode_then_decode_gives_the_crop_keypoints_back():
    codec = HeatmapCodec(96, 24, 1.5)
    kp = torch.tensor([[10.3, 50.0], [80.7, 13.2], [float("nan"), float("nan")], [96.5, 40.0], [-3.0, 5.0]])
    heatmaps, weight = codec.encode(kp)
    assert heatmaps.shape == (5, 24, 24) and heatmaps.dtype == torch.float32
    # missing, and outside the heatmap (past the crop's last pixel edge, or before its first)
    assert weight.tolist() == [1, 1, 0, 0, 0]
    assert heatmaps[2:].abs().max() == 0
    xy, peak = codec.decode(heatmaps[None])  # a leading batch axis
    assert xy.shape == (1, 5, 2)
    assert torch.allclose(xy[0, :2], kp[:2], atol=1e-2), (xy[0, :2] - kp[:2]).abs().max()
    assert torch.allclose(peak[0, :2], torch.ones(2), atol=1e-3) and (peak[0, 2:] == 0).all()
    assert codec.blank(3).shape == (3, 24, 24) and codec.blank(3).abs().max() == 0


def test_the_codec_is_plain_values_and_frozen():
    codec = HeatmapCodec(64, 16, 1)
    assert codec.sigma == 1.0 and isinstance(codec.sigma, float)  # 1 and 1.0 are one codec
    assert codec.as_dict() == {"input_size": 64, "heatmap_size": 16, "sigma": 1.0}
    assert HeatmapCodec(**codec.as_dict()) == codec
    assert HeatmapCodec() == HeatmapCodec(256, 64, 2.0) and HeatmapCodec().stride == 4.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        codec.sigma = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "kwargs, problem",
    [
        (dict(input_size=0), "input_size must be a positive integer"),
        (dict(input_size=128.0), "input_size must be a positive integer"),
        (dict(heatmap_size=-4), "heatmap_size must be a positive integer"),
        (dict(heatmap_size=True), "heatmap_size must be a positive integer"),
        (dict(input_size=32, heatmap_size=64), r"heatmap_size \(64\) must not exceed input_size \(32\)"),
        (dict(sigma=0.0), "sigma must be a finite number > 0"),
        (dict(sigma=-1), "sigma must be a finite number > 0"),
        (dict(sigma=float("nan")), "sigma must be a finite number > 0"),
        (dict(sigma=float("inf")), "sigma must be a finite number > 0"),
        (dict(sigma="2"), "sigma must be a finite number > 0"),
    ],
)
def test_settings_that_cannot_work_are_refused_when_built(kwargs, problem):
    with pytest.raises(ConfigError, match=problem):
        HeatmapCodec(**kwargs)
