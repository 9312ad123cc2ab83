"""HRNet backbones from timm, built from scratch (random init) and returning stride-4 features.

Any timm ``hrnet_*`` name works (``hrnet_w32`` as in the paper for GPU runs,
``hrnet_w18_small`` for modest CPUs), plus slim variants of the same architecture for the
2-core CPU demo: ``hrnet_tiny_w16`` and ``hrnet_tiny_w8`` (timm's HRNet with a narrow stem, one
block per branch and branch widths w, 2w, 4w, 8w), and ``hrnet_lite_w16``: ``hrnet_tiny_w16`` with
a basic block of w channels as its first stage instead of a bottleneck of 4 x 2w (the first stage
and the transition out of it are 43% of ``hrnet_tiny_w16``'s convolutions' multiply-adds at 128
px, 17% of the lite one's, which has 68% of the total). All four branch outputs are upsampled to
stride 4 and concatenated (the HRNetV2 representation), so the head sees every resolution.
Weights never come from the network: ``pretrained`` is always False here; the detector loads
initial weights from a local file when asked.
"""

from __future__ import annotations

from typing import cast

import timm
import torch
import torch.nn.functional as F
from timm.models import FeatureInfo
from torch import Tensor, nn

from mbw.errors import ConfigError


def _tiny_cfg(w: int, lite: bool = False) -> dict:
    def stage(branches: int, block: str = "BASIC") -> dict:
        return dict(
            num_modules=1,
            num_branches=branches,
            block_type=block,
            num_blocks=(1,) * branches,
            num_channels=tuple(w * 2**i for i in range(branches)),
            fuse_method="SUM",
        )

    s1 = dict(
        num_modules=1,
        num_branches=1,
        block_type="BASIC" if lite else "BOTTLENECK",
        num_blocks=(1,),
        num_channels=(w,) if lite else (2 * w,),
        fuse_method="SUM",
    )
    return dict(stem_width=16, stage1=s1, stage2=stage(2), stage3=stage(3), stage4=stage(4))


#: the stride of every HRNet's coarsest branch: its branches fuse only when the input's sides are
#: multiples of it
INPUT_MULTIPLE = 32

#: slim variants: name -> (timm base model, cfg overrides)
TINY: dict[str, tuple[str, dict]] = {
    "hrnet_tiny_w16": ("hrnet_w18_small", _tiny_cfg(16)),
    "hrnet_tiny_w8": ("hrnet_w18_small", _tiny_cfg(8)),
    "hrnet_lite_w16": ("hrnet_w18_small", _tiny_cfg(16, lite=True)),
}


def available_backbones() -> list[str]:
    """Names accepted by :func:`build_backbone`."""
    return sorted(set(timm.list_models("hrnet*")) | set(TINY))


class HRNetBackbone(nn.Module):
    """(B, 3, H, W) -> (B, C, H/4, W/4): HRNet branches fused at stride 4."""

    def __init__(self, name: str) -> None:
        super().__init__()
        if name in TINY:
            base, overrides = TINY[name]
        elif name in timm.list_models("hrnet*"):
            base, overrides = name, {}
        else:
            raise ConfigError(f"unknown detector backbone {name!r}; choose one of {', '.join(available_backbones())}")
        self.name = name
        self.body = timm.create_model(
            base,
            pretrained=False,
            features_only=True,
            feature_location="",
            out_indices=(1, 2, 3, 4),
            **overrides,
        )
        info = cast(FeatureInfo, self.body.feature_info)  # nn.Module's __getattr__ types it Tensor | Module
        self.out_channels = int(sum(info.channels()))

    def forward(self, x: Tensor) -> Tensor:
        feats = self.body(x)  # 4 x (B, C_i, H/2^(i+2), W/2^(i+2))
        size = feats[0].shape[-2:]
        ups = [feats[0]] + [F.interpolate(f, size=size, mode="bilinear", align_corners=False) for f in feats[1:]]
        return torch.cat(ups, 1)  # (B, sum C_i, H/4, W/4)


def build_backbone(name: str) -> HRNetBackbone:
    """An HRNet backbone by name (see :func:`available_backbones`), randomly initialised."""
    return HRNetBackbone(name)
