"""HRNet backbones: stride-4 fused features, the slim CPU variants, no downloads, bad names."""

import pytest
import torch
from torch import nn

from mbw.errors import ConfigError
from mbw.models.backbones import available_backbones, build_backbone


@pytest.mark.parametrize(("name", "channels"), [("hrnet_tiny_w8", 8 * 15), ("hrnet_tiny_w16", 16 * 15),
                                                      ("hrnet_lite_w16", 16 * 15)])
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


def multiply_adds(module: nn.Module, x: torch.Tensor) -> int:
    """The convolutions' multiply-adds of one forward pass."""
    total = 0

    def count(m, args, out):
        nonlocal total
        k = m.kernel_size[0] * m.kernel_size[1]
        total += out.numel() * (m.in_channels // m.groups) * k

    hooks = [m.register_forward_hook(count) for m in module.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        module(x)
    for h in hooks:
        h.remove()
    return total


def test_the_lite_variant_keeps_the_branches_and_cuts_the_first_stage():
    tiny, lite = build_backbone("hrnet_tiny_w16"), build_backbone("hrnet_lite_w16")
    x = torch.rand(1, 3, 128, 128)
    assert multiply_adds(lite, x) < 0.75 * multiply_adds(tiny, x)
    # the branches after the first stage are the same layers
    names = {n: p.shape for n, p in tiny.named_parameters() if n.startswith("body.stage")}
    assert names == {n: p.shape for n, p in lite.named_parameters() if n.startswith("body.stage")}


def test_unknown_name():
    with pytest.raises(ConfigError, match="hrnet_w32"):
        build_backbone("vgg16")
