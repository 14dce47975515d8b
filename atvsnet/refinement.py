"""Refinement (paper Sec. 4.3): a 3-D U-Net infers a residual for the filtered cost volume.

Per pair, at 1/4 resolution: four stems (photometric, geometric, logits, hull; the table in
``docs/model.md``), each a ``cb(., b, 1)`` block, concatenated and passed through the U-Net (the
CRM's hourglass without dense skips); the residual is added to the volume it refines:
``C^R = C + C^delta``. A stem exists when one of its config names is in ``refine_inputs``.
Disparities are in units of the plane range ``interval * D``, so the refinement does not see
the scene's scale.

All geometry comes from mvsgeom (:func:`photometric_inputs`, :func:`geometric_inputs`).
"""

from __future__ import annotations

import torch
from torch import nn

import mvsgeom
from atvsnet._blocks import ConvBlock3d, head3d
from atvsnet.config import ATVSNetConfig
from atvsnet.regularization import Hourglass


def photometric_channels(config: ATVSNetConfig) -> int:
    """Channels of the photometric stem's input (0: no photometric stem)."""
    if not config.uses_photometric:
        return 0
    return config.low_level_channels * (1 + sum(n in config.refine_inputs for n in ("V_p", "e_p")))


def geometric_channels(config: ATVSNetConfig) -> int:
    """Channels of the geometric stem's input (0: no geometric stem)."""
    if not config.uses_geometric:
        return 0
    return 1 + 2 * ("V_g" in config.refine_inputs) + ("e_g" in config.refine_inputs)


class Refinement(nn.Module):
    """Stems + 3-D U-Net: the residual for a filtered volume, and the refined output head.

    Args:
        config: uses ``refine_inputs`` (which stems), ``refine_channels`` (stem width b_r;
            U-Net 2 b_r, 4 b_r, 8 b_r), ``crm_channels`` (channels of the volume and residual).

    Shapes:
        ``forward(volume (B, C, D, h, w), logits (B, D, h, w), *, photometric (B, Cp, D, h, w),
        geometric (B, Cg, D, h, w), hull (B, 1, D, h, w))`` -> refined volume ``(B, C, D, h, w)``;
        the stems the config does not build take ``None``. ``logits(volume)``: the output head,
        ``(B, C, D, h, w) -> (B, D, h, w)``. D, h, w must be divisible by 8.

    Example:
        >>> cfg = ATVSNetConfig.tiny()
        >>> ref = Refinement(cfg)
        >>> B, D, h, w = 1, 8, 8, 16
        >>> volume, logits = torch.rand(B, 4, D, h, w), torch.rand(B, D, h, w)
        >>> refined = ref(volume, logits, photometric=torch.rand(B, 12, D, h, w),
        ...               geometric=torch.rand(B, 4, D, h, w), hull=torch.rand(B, 1, D, h, w))
        >>> refined.shape, ref.logits(refined).shape
        (torch.Size([1, 4, 8, 8, 16]), torch.Size([1, 8, 8, 16]))
    """

    def __init__(self, config: ATVSNetConfig):
        super().__init__()
        b = config.refine_channels
        kw = dict(norm=config.norm, groups=config.norm_groups)
        stem_inputs = {
            "photometric": photometric_channels(config),
            "geometric": geometric_channels(config),
            "logits": 1,
            "hull": 1 if config.uses_hull else 0,
        }
        self.stems = nn.ModuleDict(
            {name: ConvBlock3d(c, b, **kw) for name, c in stem_inputs.items() if c > 0}
        )
        self.unet = Hourglass(len(self.stems) * b, b, out_channels=config.crm_channels, **kw)
        self.head = head3d(config.crm_channels)

    def forward(
        self,
        volume: torch.Tensor,
        logits: torch.Tensor,
        *,
        photometric: torch.Tensor | None = None,
        geometric: torch.Tensor | None = None,
        hull: torch.Tensor | None = None,
    ) -> torch.Tensor:
        given = {"photometric": photometric, "geometric": geometric, "logits": logits, "hull": hull}
        for name, x in given.items():
            if (x is not None) != (name in self.stems):
                need = "needs" if name in self.stems else "was built without"
                raise ValueError(f"Refinement {need} the {name!r} input (refine_inputs of the config)")
        stems = [stem(_as_volume(given[name])) for name, stem in self.stems.items()]
        r = torch.cat(stems, dim=1)  # (B, len(stems) b_r, D, h, w)
        residual, _, _ = self.unet(r)  # (B, C, D, h, w)
        return volume + residual

    def logits(self, volume: torch.Tensor) -> torch.Tensor:
        """The refined output head: ``(B, C, D, h, w) -> (B, D, h, w)``."""
        return self.head(volume).squeeze(1)


def _as_volume(x: torch.Tensor) -> torch.Tensor:
    """``(B, D, h, w)`` logits -> ``(B, 1, D, h, w)``; volumes pass through."""
    return x.unsqueeze(1) if x.dim() == 4 else x


def _tile(x: torch.Tensor, num_planes: int) -> torch.Tensor:
    """``(B, C, h, w) -> (B, C, D, h, w)``, a broadcast view (no copy until concatenated)."""
    return x.unsqueeze(2).expand(-1, -1, num_planes, -1, -1)


def plane_range(planes: torch.Tensor) -> torch.Tensor:
    """``interval * D`` per batch item, ``(B, D) -> (B,)``: the unit of the geometric inputs.

    For uniform planes ``interval = (d_last - d_first) / (D - 1)``.

    Example:
        >>> plane_range(torch.tensor([[0.0, 0.5, 1.0, 1.5]])).tolist()  # 0.5 * 4, not 1.5
        [2.0]
    """
    D = planes.shape[1]
    span = (planes[:, -1] - planes[:, 0]).abs() * D / max(D - 1, 1)
    return span.clamp_min(torch.finfo(planes.dtype).tiny)


def photometric_inputs(
    low_ref: torch.Tensor,
    low_src: torch.Tensor,
    planes: torch.Tensor,
    disparity_ref: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    volume: bool = True,
    error: bool = True,
    chunk: int | None = None,
) -> torch.Tensor:
    """The photometric stem's input: ``[V_p, e_p tiled, F^l_ref tiled]``.

    ``V_p(u, d_i) = |F^l_src(pi_src(u, d_i)) - F^l_ref(u)|`` (0 where the source does not see
    it) and ``e_p = |F^l_src(pi_src(u, d_ref(u))) - F^l_ref(u)|`` (paper Eq. 5), via
    ``mvsgeom.plane_sweep`` and ``mvsgeom.photometric_error``.

    Args:
        low_ref, low_src: ``(B, F_l, h, w)`` low-level features.
        planes: ``(B, D)``.
        disparity_ref: ``(B, 1, h, w)`` the initial reference disparity.
        K_ref, K_src: ``(B, 3, 3)`` at the feature resolution; src_T_ref: ``(B, 4, 4)``.
        volume: include ``V_p``; error: include ``e_p``.
        chunk: planes per ``plane_sweep`` call.

    Returns:
        ``(B, F_l * (volume + error + 1), D, h, w)``.

    Example:
        >>> K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 3.5], [0, 0, 1]]])
        >>> low = torch.rand(1, 4, 8, 16)
        >>> planes, d = torch.linspace(0.1, 0.8, 8)[None], torch.full((1, 1, 8, 16), 0.5)
        >>> photometric_inputs(low, low, planes, d, K, K, torch.eye(4)[None]).shape
        torch.Size([1, 12, 8, 8, 16])
    """
    D = planes.shape[1]
    parts = []
    if volume:
        warped, mask = mvsgeom.plane_sweep(
            low_src, planes, K_ref, K_src, src_T_ref, ref_size=tuple(low_ref.shape[-2:]), chunk=chunk
        )  # (B, F_l, D, h, w), (B, D, h, w)
        parts.append((warped - low_ref.unsqueeze(2)).abs() * mask.unsqueeze(1))
        del warped
    if error:
        e_p, _ = mvsgeom.photometric_error(low_ref, low_src, disparity_ref, K_ref, K_src, src_T_ref)
        parts.append(_tile(e_p, D))  # (B, F_l, D, h, w)
    parts.append(_tile(low_ref, D))
    return torch.cat(parts, dim=1)


def geometric_inputs(
    disparity_ref: torch.Tensor,
    disparity_src: torch.Tensor,
    planes: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    volume: bool = True,
    error: bool = True,
    sample_at: str = "estimate",
) -> torch.Tensor:
    """The geometric stem's input: ``[V_g^ref, V_g^src, e_g tiled, d_ref tiled]`` / plane range.

    ``V_g`` from ``mvsgeom.geometric_cost_volume`` (paper Eq. 2, 4), ``e_g`` from
    ``mvsgeom.geometric_error`` (Eq. 6); all divided by ``interval * D`` (:func:`plane_range`),
    ``d_ref`` as ``(d_ref - d_0) / (interval * D)``.

    Args:
        disparity_ref: ``(B, 1, h, w)`` initial reference disparity.
        disparity_src: ``(B, 1, h, w)`` the source view's disparity (source -> reference run).
        planes: ``(B, D)``.
        K_ref, K_src: ``(B, 3, 3)`` at the map resolution; src_T_ref: ``(B, 4, 4)``.
        volume: include ``V_g``; error: include ``e_g``.
        sample_at: passed to ``mvsgeom.geometric_cost_volume``.

    Returns:
        ``(B, 2 * volume + error + 1, D, h, w)``.

    Example:
        >>> K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 3.5], [0, 0, 1]]])
        >>> planes, d = torch.linspace(0.1, 0.8, 8)[None], torch.full((1, 1, 8, 16), 0.5)
        >>> geometric_inputs(d, d, planes, K, K, torch.eye(4)[None]).shape
        torch.Size([1, 4, 8, 8, 16])
    """
    D = planes.shape[1]
    unit = plane_range(planes)[:, None, None, None]  # (B, 1, 1, 1)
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
