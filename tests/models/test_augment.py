"""Photometric augmentation of crop batches."""

import torch

from mbw.models.augment import PhotometricAugment


def test_photometric_augment_keeps_shape_and_range():
    torch.manual_seed(0)
    x = torch.rand(4, 3, 32, 32)
    y = PhotometricAugment()(x)
    assert y.shape == x.shape and y.min() >= 0 and y.max() <= 1 and not torch.equal(x, y)
