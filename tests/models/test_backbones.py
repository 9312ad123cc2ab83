"""HRNet backbones: stride-4 fused features, the slim CPU variants, no downloads, bad names."""

import pytest
import torch

from mbw.errors import ConfigError
from mbw.models.backbones import available_backbones, build_backbone


@pytest.mark.parametrize(("name", "channels"), [("hrnet_tiny_w8", 8 * 15), ("hrnet_tiny_w16", 16 * 15)])
def test_tiny_variants_give_stride_4_features(name, channels):
    bb = build_backbone(name).eval()
    with torch.no_grad():
        y = bb(torch.rand(2, 3, 64, 96))
    assert y.shape == (2, channels, 16, 24) and bb.out_channels == channels


def test_timm_names_are_available_and_slim_variants_are_smaller():
    names = available_backbones()
    assert {"hrnet_w32", "hrnet_w18_small", "hrnet_tiny_w8", "hrnet_tiny_w16"} <= set(names)
    n8 = sum(p.numel() for p in build_backbone("hrnet_tiny_w8").parameters())
    n18 = sum(p.numel() for p in build_backbone("hrnet_w18_small").parameters())
    assert n8 < n18 / 3


def test_unknown_name():
    with pytest.raises(ConfigError, match="hrnet_w32"):
        build_backbone("vgg16")
