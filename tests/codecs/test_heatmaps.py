"""Heatmap targets and decoding: sub-pixel exact round trip, missing joints, coordinate maps."""

import numpy as np
import torch

from mbw.codecs.heatmaps import crop_to_heatmap, decode_heatmaps, gaussian_heatmaps, heatmap_to_crop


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
    xy = torch.tensor([[0.0, 0.0], [127.0, 63.5], [-0.5, 12.25]])
    h = crop_to_heatmap(xy, 128, 32)
    assert torch.allclose(heatmap_to_crop(h, 128, 32), xy)
    # pixel edges line up: crop edge -0.5 is heatmap edge -0.5
    assert torch.allclose(crop_to_heatmap(torch.tensor([-0.5, 127.5]), 128, 32), torch.tensor([-0.5, 31.5]))
