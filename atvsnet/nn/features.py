"""Feature extraction: the FEM with spatial pyramid pooling and the shallow low-level net.

Both give 1/4-resolution maps (intrinsics ``mvsgeom.scale_intrinsics(K, 0.25)``); sizes: ``docs/model.md``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from atvsnet.nn.blocks import ConvNormReLU2d, residual_stage
from atvsnet.nn.config import ATVSNetConfig


class SpatialPyramidPooling(nn.Module):
    """Average pools (``stride = kernel``, clamped to half the map per axis: every branch keeps 2 cells),
    each -> 3x3 conv-norm-ReLU -> bilinear upsampling back: ``(B, C, h, w) -> (B, len(pools) c_out, h, w)``."""

    def __init__(
        self, c_in: int, c_out: int, *, pools: tuple[int, ...], norm: str, groups: int = 8
    ):
        super().__init__()
        self.pools = tuple(pools)
        self.branches = nn.ModuleList(
            ConvNormReLU2d(c_in, c_out, norm=norm, groups=groups) for _ in self.pools
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        outs = []
        for pool, branch in zip(self.pools, self.branches):
            y = F.avg_pool2d(
                x, (min(pool, max(h // 2, 1)), min(pool, max(w // 2, 1))), ceil_mode=True
            )
            outs.append(F.interpolate(branch(y), size=(h, w), mode="bilinear", align_corners=False))
        return torch.cat(outs, dim=1)  # (B, len(pools) * c_out, h, w)


class FEM(nn.Module):
    """The release's feature extraction module, ``(B, 3, H, W) -> (B, F, H / 4, W / 4)``: stem, residual
    stages w, 2w (stride 2), 4w (dilation 2), 4w (dilation 4), SPP, fusion (``docs/model.md``)."""

    def __init__(self, config: ATVSNetConfig):
        super().__init__()
        w, units = config.fem_width, config.fem_units
        kw = dict(norm=config.norm, groups=config.norm_groups)
        self.stem = nn.Sequential(
            ConvNormReLU2d(3, w, stride=2, **kw),
            ConvNormReLU2d(w, w, **kw),
            ConvNormReLU2d(w, w, **kw),
        )
        self.stage1 = residual_stage(w, w, units[0], **kw)
        self.stage2 = residual_stage(w, 2 * w, units[1], stride=2, **kw)
        self.stage3 = residual_stage(2 * w, 4 * w, units[2], dilation=2, **kw)
        self.stage4 = residual_stage(4 * w, 4 * w, units[3], dilation=4, **kw)
        self.spp = SpatialPyramidPooling(4 * w, w, pools=config.spp_pools, **kw)
        fused = 2 * w + 4 * w + len(config.spp_pools) * w  # concat [stage 2, stage 4, SPP]
        self.fuse = nn.Sequential(
            ConvNormReLU2d(fused, 4 * w, **kw),
            nn.Conv2d(4 * w, config.feature_channels, 1, bias=False),
        )

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        quarter = self.stage2(self.stage1(self.stem(image)))  # (B, 2w, H/4, W/4); the stem halves
        x = self.stage4(self.stage3(quarter))  # (B, 4w, H/4, W/4)
        x = torch.cat([quarter, x, self.spp(x)], dim=1)  # (B, 6w + len(pools) w, H/4, W/4)
        return self.fuse(x)  # (B, F, H/4, W/4)


class LowLevelFeatures(nn.Module):
    """The refinement's F^l: residual units (the first at stride 4) + 1x1 conv,
    ``(B, 3, H, W) -> (B, F_l, H / 4, W / 4)``."""

    def __init__(self, config: ATVSNetConfig):
        super().__init__()
        c = config.low_level_channels
        self.units = residual_stage(
            3, c, config.low_level_units, stride=4, norm=config.norm, groups=config.norm_groups
        )
        self.out = nn.Conv2d(c, c, 1, bias=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.out(self.units(image))  # (B, F_l, H/4, W/4)


class FeatureExtractor(nn.Module):
    """Per-view features: the FEM's F^h and, when the refinement uses it, the low-level F^l.

    ``(B, 3, H, W) -> ((B, F, H/4, W/4), (B, F_l, H/4, W/4) or None)``.

    Example:
        >>> high, low = FeatureExtractor(ATVSNetConfig.tiny())(torch.rand(1, 3, 64, 96))
        >>> high.shape, low.shape
        (torch.Size([1, 8, 16, 24]), torch.Size([1, 4, 16, 24]))
    """

    def __init__(self, config: ATVSNetConfig):
        super().__init__()
        self.fem = FEM(config)
        self.low_level = LowLevelFeatures(config) if config.uses_photometric else None

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        # NCHW whatever the caller's strides (scenes store images channels-last): oneDNN's
        # channels-last backward of a strided 1x1 convolution with 3-4 input channels corrupts
        # memory on AVX2-only CPUs (torch 2.13 CPU build, one thread).
        image = image.contiguous()
        low = None if self.low_level is None else self.low_level(image)
        return self.fem(image), low
