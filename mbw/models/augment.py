"""Photometric augmentation of crop batches on the model's device (kornia)."""

from __future__ import annotations

import kornia.augmentation as KA
from torch import Tensor, nn


class PhotometricAugment(nn.Module):
    """Colour jitter and Gaussian blur (kornia) on a batch (B, 3, S, S) in [0, 1]; geometry untouched."""

    def __init__(self, jitter: float = 0.3, hue: float = 0.03, blur_prob: float = 0.3) -> None:
        super().__init__()
        self.ops = nn.Sequential(
            KA.ColorJiggle(jitter, jitter, jitter, hue, p=0.8),
            KA.RandomGaussianBlur((5, 5), (0.1, 1.5), p=blur_prob),
        )

    def forward(self, images: Tensor) -> Tensor:
        return self.ops(images).clamp(0.0, 1.0)
