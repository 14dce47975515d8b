"""Refinement (paper Sec. 4.3): a 3-D U-Net infers a residual for the filtered cost volume.

Per pair, at 1/4 resolution: up to four stems (tabled in ``docs/model.md``) into the U-Net (the CRM's
hourglass without dense skips); ``C^R = C + C^delta``. The stems' inputs' geometry is mvsgeom's.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

import mvsgeom
from atvsnet.nn.blocks import ConvBlock3d, head3d
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.regularization import Hourglass


class Refinement(nn.Module):
    """Stems + 3-D U-Net: the refined volume ``C + C^delta``, and the refined output head.

    ``forward(volume (B, C, D, h, w), logits (B, D, h, w), *, photometric, geometric, hull)`` (the
    stems' inputs ``(B, Cs, D, h, w)``, None for a stem not built) -> ``(B, C, D, h, w)``;
    ``logits(volume) -> (B, D, h, w)``. D, h, w divisible by 8.

    Example:
        >>> ref = Refinement(ATVSNetConfig.tiny())
        >>> B, D, h, w = 1, 8, 8, 16
        >>> volume, logits = torch.rand(B, 4, D, h, w), torch.rand(B, D, h, w)
        >>> refined = ref(volume, logits, photometric=torch.rand(B, 12, D, h, w),
        ...               geometric=torch.rand(B, 4, D, h, w), hull=torch.rand(B, 1, D, h, w))
        >>> refined.shape, ref.logits(refined).shape
        (torch.Size([1, 4, 8, 8, 16]), torch.Size([1, 8, 8, 16]))
    """

    def __init__(self, config: ATVSNetConfig):
        super().__init__()
        b, inputs = config.refine_channels, config.refine_inputs
        kw = dict(norm=config.norm, groups=config.norm_groups)
        photometric = config.low_level_channels * (1 + ("V_p" in inputs) + ("e_p" in inputs))
        geometric = 1 + 2 * ("V_g" in inputs) + ("e_g" in inputs)
        stem_inputs = {  # input channels of each stem (0: not built)
            "photometric": photometric if config.uses_photometric else 0,
            "geometric": geometric if config.uses_geometric else 0,
            "logits": 1,
            "hull": 1 if config.uses_hull else 0,
        }
        self.stems = nn.ModuleDict(
            {name: ConvBlock3d(c, b, **kw) for name, c in stem_inputs.items() if c > 0}
        )
        self.unet = Hourglass(len(self.stems) * b, b, out_channels=config.crm_channels, **kw)
        self.head = head3d(config.crm_channels)

    def forward(
        self, volume: Tensor, logits: Tensor, *, photometric=None, geometric=None, hull=None
    ) -> Tensor:
        given = {"photometric": photometric, "geometric": geometric, "logits": logits, "hull": hull}
        for name, x in given.items():
            if (x is not None) != (name in self.stems):
                need = "needs" if name in self.stems else "was built without"
                raise ValueError(
                    f"Refinement {need} the {name!r} input (the config's refine_inputs)"
                )
        given["logits"] = logits.unsqueeze(1)  # (B, 1, D, h, w), like the other inputs
        r = torch.cat([stem(given[name]) for name, stem in self.stems.items()], 1)  # (B, n b_r, ..)
        residual, _, _ = self.unet(r)  # (B, C, D, h, w)
        return volume + residual

    def logits(self, volume: Tensor) -> Tensor:
        """The refined output head: ``(B, C, D, h, w) -> (B, D, h, w)``."""
        return self.head(volume).squeeze(1)


def _tile(x: Tensor, num_planes: int) -> Tensor:
    """``(B, C, h, w) -> (B, C, D, h, w)``, a broadcast view (no copy until concatenated)."""
    return x.unsqueeze(2).expand(-1, -1, num_planes, -1, -1)


def photometric_inputs(
    low_ref: Tensor,
    low_src: Tensor,
    planes: Tensor,
    disparity_ref: Tensor,
    K_ref: Tensor,
    K_src: Tensor,
    src_T_ref: Tensor,
    *,
    volume: bool = True,
    error: bool = True,
    chunk: int | None = None,
) -> Tensor:
    """The photometric stem's input ``[V_p, e_p tiled, F^l_ref tiled]``, ``(B, F_l * (volume + error + 1), D, h, w)``,
    from ``F^l (B, F_l, h, w)``, ``planes (B, D)``, ``disparity_ref (B, 1, h, w)`` and cameras at 1/4.

    ``V_p(u, d_i) = |F^l_src(pi_src(u, d_i)) - F^l_ref(u)|`` (``mvsgeom.plane_sweep``, ``chunk``
    planes at a time; 0 where unseen); ``e_p``: ``mvsgeom.photometric_error`` (paper Eq. 5).

    Example:
        >>> K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 3.5], [0, 0, 1]]])
        >>> low = torch.rand(1, 4, 8, 16)
        >>> planes, d = torch.linspace(0.1, 0.8, 8)[None], torch.full((1, 1, 8, 16), 0.5)
        >>> photometric_inputs(low, low, planes, d, K, K, torch.eye(4)[None]).shape
        torch.Size([1, 12, 8, 8, 16])
    """
    D, cams = planes.shape[1], (K_ref, K_src, src_T_ref)
    parts = []
    if volume:
        size = tuple(low_ref.shape[-2:])
        warped, mask = mvsgeom.plane_sweep(low_src, planes, *cams, ref_size=size, chunk=chunk)
        # (B, F_l, D, h, w), (B, D, h, w)
        parts.append((warped - low_ref.unsqueeze(2)).abs() * mask.unsqueeze(1))
        del warped
    if error:
        e_p, _ = mvsgeom.photometric_error(low_ref, low_src, disparity_ref, *cams)
        parts.append(_tile(e_p, D))  # (B, F_l, D, h, w)
    parts.append(_tile(low_ref, D))
    return torch.cat(parts, dim=1)


def geometric_inputs(
    disparity_ref: Tensor,
    disparity_src: Tensor,
    planes: Tensor,
    K_ref: Tensor,
    K_src: Tensor,
    src_T_ref: Tensor,
    *,
    volume: bool = True,
    error: bool = True,
    sample_at: str = "estimate",
) -> Tensor:
    """The geometric stem's input ``[V_g^ref, V_g^src, e_g tiled, d_ref - d_0 tiled] / (interval * D)``,
    ``(B, 2 * volume + error + 1, D, h, w)``, from ``(B, 1, h, w)`` disparities, ``planes (B, D)``
    and cameras at 1/4. ``V_g``: ``mvsgeom.geometric_cost_volume`` (paper Eq. 2, 4; ``sample_at``
    is its), ``e_g``: ``mvsgeom.geometric_error`` (Eq. 6), the unit ``mvsgeom.plane_span``.

    Example:
        >>> K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 3.5], [0, 0, 1]]])
        >>> planes, d = torch.linspace(0.1, 0.8, 8)[None], torch.full((1, 1, 8, 16), 0.5)
        >>> geometric_inputs(d, d, planes, K, K, torch.eye(4)[None]).shape
        torch.Size([1, 4, 8, 8, 16])
    """
    D = planes.shape[1]
    unit = mvsgeom.plane_span(planes)[:, None, None, None]  # (B, 1, 1, 1)
    parts = []
    if volume:
        v_g, _ = mvsgeom.geometric_cost_volume(
            disparity_ref, disparity_src, planes, K_ref, K_src, src_T_ref, sample_at=sample_at
        )  # (B, 2, D, h, w)
        parts.append(v_g / unit.unsqueeze(1))
    if error:
        e_g, _ = mvsgeom.geometric_error(disparity_ref, disparity_src, K_ref, K_src, src_T_ref)
        parts.append(_tile(e_g / unit, D))  # (B, 1, D, h, w)
    parts.append(_tile((disparity_ref - planes[:, :1, None, None]) / unit, D))
    return torch.cat(parts, dim=1)
