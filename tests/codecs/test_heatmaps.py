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


def test_top_k_peaks_are_the_separate_blobs_highest_first_and_sub_pixel():
    from mbw.codecs.heatmaps import heatmap_peaks

    # one map with three Gaussian blobs of different heights, one map with a single blob
    centres = torch.tensor([[5.3, 6.6], [20.2, 9.7], [12.6, 24.4]])
    heights = torch.tensor([0.5, 0.9, 0.3])
    blobs = gaussian_heatmaps(centres[None], (32, 32), 1.5)[0] * heights[:, None, None]  # (3, h, w)
    hm = torch.stack([blobs.max(0).values, blobs[1]])  # (P=2, h, w)
    xy, val = heatmap_peaks(hm, k=3, radius=2)
    assert xy.shape == (2, 3, 2) and val.shape == (2, 3)
    order = [1, 0, 2]
    assert torch.allclose(xy[0], centres[order], atol=5e-3), xy[0]
    assert torch.allclose(val[0], heights[order], atol=2e-3)
    # the single blob: one peak, the rest missing (its flanks are not peaks)
    assert torch.allclose(xy[1, 0], centres[1], atol=5e-3)
    assert torch.isnan(xy[1, 1:]).all() and (val[1, 1:] == 0).all()
    # the first peak is what decode_heatmaps returns
    xy1, conf1 = decode_heatmaps(hm)
    assert torch.allclose(xy[:, 0], xy1) and torch.allclose(val[:, 0], conf1)


def test_top_k_peaks_suppress_neighbours_keep_one_pixel_of_a_plateau_and_batch():
    from mbw.codecs.heatmaps import heatmap_peaks

    hm = torch.zeros(2, 1, 16, 16)  # (B, P, h, w)
    hm[0, 0, 4, 4] = hm[0, 0, 4, 5] = 0.8  # a two-pixel plateau: one peak
    hm[0, 0, 4, 7] = 0.6  # within radius 2 of the plateau: suppressed
    hm[0, 0, 12, 12] = 0.4
    hm[1, 0, 8, 8] = 1.0
    xy, val = heatmap_peaks(hm, k=3, radius=2)
    assert xy.shape == (2, 1, 3, 2)
    assert torch.allclose(val[0, 0, :2], torch.tensor([0.8, 0.4])) and val[0, 0, 2] == 0
    assert xy[0, 0, 0, 1] == 4 and 4 <= xy[0, 0, 0, 0] <= 5 and torch.equal(xy[0, 0, 1], torch.tensor([12.0, 12.0]))
    assert val[1, 0, 0] == 1.0 and torch.isnan(xy[1, 0, 1:]).all()
    # radius 0: every pixel competes, so the plateau's second pixel is the second peak
    _, val0 = heatmap_peaks(hm[:1], k=3, radius=0)
    assert torch.allclose(val0[0, 0], torch.tensor([0.8, 0.8, 0.6]))
