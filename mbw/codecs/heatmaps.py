"""The heatmap codec: Gaussian targets, sub-pixel peak decoding and each peak's value.

:class:`HeatmapCodec` is the one home of the crop size, the heatmap size and the target sigma
(as mmpose's codec objects). The detector holds it (``model.init_args.codec`` in a config, saved
in its checkpoint) and decodes with it; ``mbw fit`` links the same object into the DataModule,
whose crops encode their targets with it.

Coordinates are in pixels with pixel *centres* at integers (the OpenCV convention). A heatmap
of size ``h`` covers a crop of size ``input_size`` with stride ``s = input_size / h``; heatmap
pixel ``j`` covers crop pixels ``[j*s, (j+1)*s)``, so ``u = (j + 0.5) * s - 0.5``.

Decoding takes the argmax and refines it per axis with a parabola through the log-values of the
peak and its two neighbours. For a Gaussian peak the log is exactly quadratic, so an encoded
target decodes back to its sub-pixel position (up to float rounding).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from mbw.errors import ConfigError

_EPS = 1e-10


@dataclass(frozen=True)
class HeatmapCodec:
    """Square crops of ``input_size`` pixels encoded as ``heatmap_size`` Gaussian heatmaps.

    Args:
        input_size: crop side in pixels.
        heatmap_size: heatmap side in pixels, at most ``input_size`` (the stride
            ``input_size / heatmap_size`` need not be an integer).
        sigma: standard deviation of the Gaussian targets, in heatmap pixels.

    Settings that cannot work are a :class:`~mbw.errors.ConfigError` when the codec is built
    (``mbw fit`` builds it while parsing the config, before any work).
    """

    input_size: int = 256
    heatmap_size: int = 64
    sigma: float = 2.0

    def __post_init__(self) -> None:
        for name in ("input_size", "heatmap_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer (pixels), got {value!r}")
        if self.heatmap_size > self.input_size:
            raise ConfigError(f"heatmap_size ({self.heatmap_size}) must not exceed input_size "
                              f"({self.input_size})")
        sigma = self.sigma
        if isinstance(sigma, bool) or not isinstance(sigma, int | float) or not (math.isfinite(sigma) and sigma > 0):
            raise ConfigError(f"sigma must be a finite number > 0 (heatmap pixels), got {sigma!r}")
        object.__setattr__(self, "sigma", float(sigma))  # 2 and 2.0 are one codec

    def as_dict(self) -> dict[str, Any]:
        """Plain values, as the detector's checkpoint holds them (no objects of ours): the codec
        is ``HeatmapCodec(**codec.as_dict())``."""
        return dataclasses.asdict(self)

    @property
    def stride(self) -> float:
        """Crop pixels per heatmap pixel."""
        return self.input_size / self.heatmap_size

    def to_heatmap(self, xy: Tensor) -> Tensor:
        """(..., 2) crop pixels -> heatmap pixels."""
        return (xy + 0.5) / self.stride - 0.5

    def to_crop(self, xy: Tensor) -> Tensor:
        """(..., 2) heatmap pixels -> crop pixels."""
        return (xy + 0.5) * self.stride - 0.5

    def encode(self, keypoints: Tensor) -> tuple[Tensor, Tensor]:
        """Training targets of keypoints in crop pixels.

        Args:
            keypoints: (..., P, 2) float crop pixels; NaN where missing.

        Returns:
            heatmaps: (..., P, h, h) float32; all zeros for a joint that is missing or outside
                the heatmap.
            weight: (..., P) float32: 1 where the joint is a target, else 0.
        """
        h = self.heatmap_size
        xy = self.to_heatmap(keypoints)  # (..., P, 2)
        inside = torch.isfinite(xy).all(-1) & (xy >= -0.5).all(-1) & (xy < h - 0.5).all(-1)
        xy = torch.where(inside[..., None], xy, torch.full_like(xy, float("nan")))
        return gaussian_heatmaps(xy, (h, h), self.sigma), inside.float()

    def blank(self, num_joints: int) -> Tensor:
        """(P, h, h) zeros: the target of a crop without keypoints (inference)."""
        return torch.zeros(num_joints, self.heatmap_size, self.heatmap_size)

    def decode(self, heatmaps: Tensor) -> tuple[Tensor, Tensor]:
        """(..., P, h, h) heatmaps -> keypoints (..., P, 2) in crop pixels (sub-pixel) and each
        joint's peak (..., P) (:func:`decode_heatmaps`)."""
        xy, peak = decode_heatmaps(heatmaps)
        return self.to_crop(xy), peak


def gaussian_heatmaps(keypoints: Tensor, size: tuple[int, int], sigma: float) -> Tensor:
    """Gaussian targets with peak 1 at each keypoint.

    Args:
        keypoints: (..., P, 2) x, y in heatmap pixels; non-finite rows give all-zero maps.
        size: (h, w) of the heatmaps.
        sigma: standard deviation in heatmap pixels.

    Returns:
        (..., P, h, w) float32.
    """
    h, w = size
    kp = keypoints.to(torch.float32)
    finite = torch.isfinite(kp).all(-1)  # (..., P)
    kp = torch.where(finite[..., None], kp, torch.zeros_like(kp))
    xs = torch.arange(w, dtype=torch.float32, device=kp.device)  # (w,)
    ys = torch.arange(h, dtype=torch.float32, device=kp.device)  # (h,)
    gx = torch.exp(-((xs - kp[..., 0:1]) ** 2) / (2 * sigma**2))  # (..., P, w)
    gy = torch.exp(-((ys - kp[..., 1:2]) ** 2) / (2 * sigma**2))  # (..., P, h)
    maps = gy[..., :, None] * gx[..., None, :]  # (..., P, h, w)
    return maps * finite[..., None, None].to(maps.dtype)


def _refine(left: Tensor, centre: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
    """Sub-pixel offset in [-0.5, 0.5] of a peak from its value and its two neighbours, and the
    log-gain of the fitted peak over ``centre`` (0 where the log-parabola does not apply)."""
    ll, lc, lr = (torch.log(t.clamp_min(_EPS)) for t in (left, centre, right))
    a = 0.5 * (ll + lr - 2 * lc)  # curvature of f(d) = a d^2 + b d + lc
    b = 0.5 * (lr - ll)
    valid = (left > _EPS) & (centre > _EPS) & (right > _EPS) & (a < -_EPS)
    safe_a = torch.where(valid, a, torch.full_like(a, -1.0))
    offset = (-b / (2 * safe_a)).clamp(-0.5, 0.5)
    gain = torch.where(valid, safe_a * offset**2 + b * offset, torch.zeros_like(a))
    quarter = 0.25 * torch.sign(right - left)  # fallback for non-positive or flat neighbours
    return torch.where(valid, offset, quarter), gain


def _refine_at(flat: Tensor, y: Tensor, x: Tensor, h: int, w: int) -> tuple[Tensor, Tensor]:
    """Sub-pixel positions and fitted peak values of the maps ``flat`` (..., h*w) at integer
    peaks ``y``, ``x`` (..., K): (..., K, 2) x, y in heatmap pixels and (..., K) clipped to [0, 1]."""
    peak = flat.gather(-1, y * w + x)  # (..., K)

    def at(dy: int, dx: int) -> Tensor:
        yy = (y + dy).clamp(0, h - 1)
        xx = (x + dx).clamp(0, w - 1)
        return flat.gather(-1, yy * w + xx)

    dx, gx = _refine(at(0, -1), peak, at(0, 1))
    dy, gy = _refine(at(-1, 0), peak, at(1, 0))
    inner_x = (x > 0) & (x < w - 1)
    inner_y = (y > 0) & (y < h - 1)
    dx, gx = torch.where(inner_x, dx, 0.0), torch.where(inner_x, gx, 0.0)
    dy, gy = torch.where(inner_y, dy, 0.0), torch.where(inner_y, gy, 0.0)
    coords = torch.stack([x.float() + dx, y.float() + dy], -1)
    value = torch.where(peak > _EPS, peak * torch.exp(gx + gy), peak)
    return coords, value.clamp(0.0, 1.0)


def decode_heatmaps(heatmaps: Tensor) -> tuple[Tensor, Tensor]:
    """Peak positions and peak values.

    Args:
        heatmaps: (..., P, h, w).

    Returns:
        coords: (..., P, 2) x, y in heatmap pixels (sub-pixel).
        peak: (..., P) the value of the fitted sub-pixel peak, clipped to [0, 1] (1 for a
            clean target).
    """
    hm = heatmaps.float()
    h, w = hm.shape[-2:]
    flat = hm.flatten(-2)  # (..., P, h*w)
    idx = flat.argmax(-1, keepdim=True)  # (..., P, 1)
    y = torch.div(idx, w, rounding_mode="floor")
    coords, peak = _refine_at(flat, y, idx - y * w, h, w)
    return coords[..., 0, :], peak[..., 0]
