"""Convolution blocks shared by the A-TVSNet modules.

Every convolution is bias-free (followed by a norm, ending a residual branch or a head, as in the
release); the norms are ``docs/model.md``'s ("Normalisation").
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from mvsgeom import check_choice

NORMS = ("batch", "instance", "group")


class _PerItemAtEval:
    """Batch statistics in training; per-item statistics (``instance_norm``) in evaluation."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            return super().forward(x)
        return F.instance_norm(
            x, weight=self.weight, bias=self.bias, use_input_stats=True, eps=self.eps
        )


class BatchNorm2d(_PerItemAtEval, nn.BatchNorm2d):
    """``nn.BatchNorm2d`` whose evaluation normalises each item by its own statistics."""


class BatchNorm3d(_PerItemAtEval, nn.BatchNorm3d):
    """``nn.BatchNorm3d`` whose evaluation normalises each item by its own statistics."""


def make_norm(kind: str, channels: int, *, dims: int, affine: bool, groups: int = 8) -> nn.Module:
    """A normalisation layer over ``channels`` channels of a ``dims``-D (2 or 3) feature map.

    Example:
        >>> make_norm("group", 12, dims=3, affine=False, groups=8).num_groups
        4
    """
    check_choice("norm", kind, NORMS)
    if kind == "group":
        return nn.GroupNorm(math.gcd(groups, channels), channels, affine=affine)
    classes = {
        "batch": (BatchNorm2d, BatchNorm3d),
        "instance": (nn.InstanceNorm2d, nn.InstanceNorm3d),
    }
    return classes[kind][dims - 2](channels, affine=affine, track_running_stats=False)


class ConvNormReLU2d(nn.Sequential):
    """3x3 (or ``kernel``) conv (``stride``) -> norm (affine) -> ReLU on ``(B, C, H, W)``."""

    def __init__(
        self, c_in: int, c_out: int, *, kernel: int = 3, stride: int = 1, norm: str, groups: int = 8
    ):
        super().__init__(
            nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=False),
            make_norm(norm, c_out, dims=2, affine=True, groups=groups),
            nn.ReLU(inplace=True),
        )


class PreActBottleneck(nn.Module):
    """Pre-activation bottleneck unit without channel reduction (the release's FEM unit, ``docs/model.md``),
    ``stride`` and ``dilation`` on its 3x3 conv: ``(B, c_in, H, W) -> (B, c_out, ceil(H / s), ceil(W / s))``."""

    def __init__(self, c_in: int, c_out: int, *, stride=1, dilation=1, norm: str, groups=8):
        super().__init__()

        def norm_relu(c: int) -> tuple[nn.Module, nn.Module]:
            return make_norm(norm, c, dims=2, affine=True, groups=groups), nn.ReLU(inplace=True)

        self.pre = nn.Sequential(
            make_norm(norm, c_in, dims=2, affine=True, groups=groups), nn.ReLU()
        )
        d = dilation
        self.branch = (
            nn.Sequential(  # created in layer order (the seeded initialisation follows it)
                nn.Conv2d(c_in, c_out, 1, bias=False),
                *norm_relu(c_out),
                nn.Conv2d(c_out, c_out, 3, stride=stride, padding=d, dilation=d, bias=False),
                *norm_relu(c_out),
                nn.Conv2d(c_out, c_out, 1, bias=False),
            )
        )
        keeps_shape = c_in == c_out and stride == 1
        self.project = None if keeps_shape else nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.pre(x)
        shortcut = x if self.project is None else self.project(p)
        return shortcut + self.branch(p)


def residual_stage(c_in: int, c_out: int, units: int, *, stride=1, **kw) -> nn.Sequential:
    """``units`` pre-activation units (``kw``: ``dilation``, ``norm``, ``groups``); the first one
    changes width and applies ``stride``."""
    first = PreActBottleneck(c_in, c_out, stride=stride, **kw)
    return nn.Sequential(first, *(PreActBottleneck(c_out, c_out, **kw) for _ in range(units - 1)))


class ConvBlock3d(nn.Sequential):
    """The release's ``cb(x, c, s)``: Conv3d 3x3x3 stride ``s`` -> norm -> ReLU, ``(B, c_in, D, H, W) ->
    (B, c_out, ceil(D / s), ceil(H / s), ceil(W / s))``."""

    def __init__(self, c_in: int, c_out: int, *, stride: int = 1, norm: str, groups: int = 8):
        super().__init__(
            nn.Conv3d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
            make_norm(norm, c_out, dims=3, affine=False, groups=groups),
            nn.ReLU(inplace=True),
        )


class DeconvBlock3d(nn.Sequential):
    """The release's ``db(x, c)``: ConvTranspose3d 3x3x3 stride 2 -> norm -> ReLU, doubling D, H, W."""

    def __init__(self, c_in: int, c_out: int, *, norm: str, groups: int = 8):
        super().__init__(
            nn.ConvTranspose3d(c_in, c_out, 3, stride=2, padding=1, output_padding=1, bias=False),
            make_norm(norm, c_out, dims=3, affine=False, groups=groups),
            nn.ReLU(inplace=True),
        )


def head3d(c_in: int) -> nn.Conv3d:
    """Output head: Conv3d 3x3x3 ``c_in -> 1``, no bias, no norm: volume ``(B, c_in, D, H, W)`` -> logits."""
    return nn.Conv3d(c_in, 1, 3, padding=1, bias=False)
