"""Cost regularization (CRM): three stacked 3-D encoder-decoders with dense skips, wired as the
release (``docs/model.md``, "CRM wiring"); the last stack's head is the output module of every volume.
"""

from __future__ import annotations

import torch
from torch import nn

from atvsnet.nn.blocks import ConvBlock3d, DeconvBlock3d, head3d
from atvsnet.nn.config import ATVSNetConfig

Maps = tuple[torch.Tensor, torch.Tensor]


class Hourglass(nn.Module):
    """One 3-D encoder-decoder (encoder 2b, 4b, 8b at stride 2), ``(B, c_in, D, H, W) -> (B, out_channels
    (default b), D, H, W)``, also returning its decoder maps ``(u1, u2)`` (the next one's ``previous``) and skips
    ``(t1, t2)`` (hourglass 0's are every decoder's ``skips``; ``docs/model.md``, "CRM wiring"): 2b at 1/2, 4b at 1/4.

    Example:
        >>> out, ups, skips = Hourglass(8, 4, norm="batch")(torch.rand(1, 8, 8, 8, 16))
        >>> out.shape, ups[0].shape, skips[1].shape
        (torch.Size([1, 4, 8, 8, 16]), torch.Size([1, 8, 4, 4, 8]), torch.Size([1, 16, 2, 2, 4]))
    """

    def __init__(
        self, c_in: int, base: int, *, out_channels: int | None = None, norm: str, groups: int = 8
    ):
        super().__init__()
        out_channels = base if out_channels is None else out_channels
        kw = dict(norm=norm, groups=groups)
        self.enc1 = ConvBlock3d(c_in, 2 * base, stride=2, **kw)
        self.enc2 = ConvBlock3d(2 * base, 4 * base, stride=2, **kw)
        self.enc3 = ConvBlock3d(4 * base, 8 * base, stride=2, **kw)
        self.skip0 = ConvBlock3d(c_in, out_channels, **kw)
        self.skip1 = ConvBlock3d(2 * base, 2 * base, **kw)
        self.skip2 = ConvBlock3d(4 * base, 4 * base, **kw)
        self.mid = ConvBlock3d(8 * base, 8 * base, **kw)
        self.up2 = DeconvBlock3d(8 * base, 4 * base, **kw)
        self.up1 = DeconvBlock3d(4 * base, 2 * base, **kw)
        self.up0 = DeconvBlock3d(2 * base, out_channels, **kw)

    def forward(
        self, x: torch.Tensor, previous: Maps | None = None, skips: Maps | None = None
    ) -> tuple[torch.Tensor, Maps, Maps]:
        e1 = self.enc1(x)  # (B, 2b, D/2, H/2, W/2)
        e2 = self.enc2(e1)  # (B, 4b, D/4, H/4, W/4)
        e3 = self.enc3(e2)  # (B, 8b, D/8, H/8, W/8)
        if previous is not None:  # dense skips from the hourglass before
            e1, e2 = e1 + previous[0], e2 + previous[1]
        t0, t1, t2 = self.skip0(x), self.skip1(e1), self.skip2(e2)
        s1, s2 = (t1, t2) if skips is None else (t1 + skips[0], t2 + skips[1])
        u2 = self.up2(self.mid(e3))  # (B, 4b, D/4, H/4, W/4)
        u1 = self.up1(u2 + s2)  # (B, 2b, D/2, H/2, W/2)
        out = self.up0(u1 + s1) + t0  # (B, out_channels, D, H, W)
        return out, (u1, u2), (t1, t2)


class CostRegularization(nn.Module):
    """The CRM: three stacked hourglasses on the concatenation volume, one head per stack.

    ``forward(cost (B, 2F, D, h, w), *, all_logits=False)`` -> the filtered volume ``(B, b, D, h, w)``
    and the three stacks' logits ``(B, D, h, w)`` (``()`` without ``all_logits``); ``logits(volume)``
    is the output module (the last stack's head). D, h, w divisible by 8.

    Example:
        >>> crm = CostRegularization(ATVSNetConfig.tiny())
        >>> filtered, stack_logits = crm(torch.rand(1, 16, 8, 8, 16), all_logits=True)
        >>> filtered.shape, len(stack_logits), stack_logits[0].shape == crm.logits(filtered).shape
        (torch.Size([1, 4, 8, 8, 16]), 3, True)
    """

    def __init__(self, config: ATVSNetConfig):
        super().__init__()
        b = config.crm_channels
        kw = dict(norm=config.norm, groups=config.norm_groups)
        first = Hourglass(2 * config.feature_channels, b, **kw)
        self.hourglasses = nn.ModuleList([first, Hourglass(b, b, **kw), Hourglass(b, b, **kw)])
        self.heads = nn.ModuleList(head3d(b) for _ in self.hourglasses)

    def forward(
        self, cost: torch.Tensor, *, all_logits: bool = False
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        x, previous, skips = self.hourglasses[0](cost)  # x: (B, b, D, h, w)
        stacks = [x]
        for hourglass in self.hourglasses[1:]:
            x, previous, _ = hourglass(x, previous, skips)  # skips stay hourglass 0's
            stacks.append(x)
        if not all_logits:
            return x, ()
        return x, tuple(
            head(v).squeeze(1) for head, v in zip(self.heads, stacks)
        )  # 3 x (B, D, h, w)

    def logits(self, volume: torch.Tensor) -> torch.Tensor:
        """The output module on a filtered volume: ``(B, b, D, h, w) -> (B, D, h, w)``."""
        return self.heads[-1](volume).squeeze(1)
