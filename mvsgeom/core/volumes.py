"""Cost-volume builders from a reference feature map and warped source volumes."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from einops import rearrange

from .checks import ShapeError, check_floating, check_shapes

__all__ = ["concat_volume", "variance_volume", "groupwise_correlation"]


def concat_volume(ref: torch.Tensor, warped: torch.Tensor) -> torch.Tensor:
    """Concatenation volume (GC-Net, DPSNet, A-TVSNet Sec. 4.2).

    Args:
        ref: ``(B, C, H, W)`` reference features.
        warped: ``(B, C, D, H, W)`` source features swept onto the reference planes.

    Returns:
        ``(B, 2C, D, H, W)``: the reference broadcast along ``D``, then the warped source.

    Example:
        >>> concat_volume(torch.rand(1, 4, 6, 8), torch.rand(1, 4, 5, 6, 8)).shape
        torch.Size([1, 8, 5, 6, 8])
    """
    check_shapes({"ref": (ref, "B C H W"), "warped": (warped, "B C D H W")})
    check_floating(ref=ref, warped=warped)
    return torch.cat([ref[:, :, None].expand_as(warped), warped], 1)


def variance_volume(
    ref: torch.Tensor, warped_views: torch.Tensor | Iterable[torch.Tensor]
) -> torch.Tensor:
    """MVSNet's variance cost ``mean_v (f_v - mean f)^2`` over the reference and every source.

    The views are streamed: two running sums (of ``f`` and ``f^2``) are kept, so peak
    memory is about two volumes plus the one being added, whatever the number of views.
    Pass a generator that warps one view at a time to benefit.

    Args:
        ref: ``(B, C, H, W)`` reference features (broadcast along ``D``).
        warped_views: ``(B, N, C, D, H, W)`` or an iterable of ``N >= 1`` volumes ``(B, C, D, H, W)``.

    Returns:
        ``(B, C, D, H, W)``, non-negative.

    Example:
        >>> ref = torch.rand(1, 4, 6, 8)
        >>> same = ref[:, :, None].expand(1, 4, 3, 6, 8)
        >>> bool(variance_volume(ref, [same, same]).abs().max() < 1e-6)
        True
    """
    check_shapes({"ref": (ref, "B C H W")})
    if isinstance(warped_views, torch.Tensor):
        check_shapes(
            {"warped_views": (warped_views, "B N C D H W")},
            dims={"B": ref.shape[0], "C": ref.shape[1]},
        )
        warped_views = warped_views.unbind(1)
    total, total_sq, n = None, None, 1
    for i, w in enumerate(warped_views):
        check_shapes(
            {f"warped_views[{i}]": (w, "B C D H W")},
            dims={"B": ref.shape[0], "C": ref.shape[1], "H": ref.shape[2], "W": ref.shape[3]},
        )
        check_floating(ref=ref, **{f"warped_views[{i}]": w})
        if total is None:  # start both running sums from the reference, broadcast along D
            r = ref[:, :, None].expand_as(w)
            total, total_sq = r.clone(), (r * r).contiguous()
        total.add_(w)  # in place: two volumes alive, plus the one being added
        total_sq.addcmul_(w, w)
        n += 1
    if total is None:
        raise ShapeError("warped_views: expected at least one source volume, got none")
    mean = total.div_(n)
    return total_sq.div_(n).addcmul_(mean, mean, value=-1).clamp_min_(0)


def groupwise_correlation(ref: torch.Tensor, warped: torch.Tensor, groups: int) -> torch.Tensor:
    """Group-wise correlation (Guo et al. 2019): mean of ``ref * warped`` within channel groups.

    Args:
        ref: ``(B, C, H, W)``; warped: ``(B, C, D, H, W)``.
        groups: ``G``, dividing ``C``.

    Returns:
        ``(B, G, D, H, W)``.

    Example:
        >>> groupwise_correlation(torch.ones(1, 8, 2, 2), torch.ones(1, 8, 3, 2, 2), 4).shape
        torch.Size([1, 4, 3, 2, 2])
    """
    check_shapes({"ref": (ref, "B C H W"), "warped": (warped, "B C D H W")})
    check_floating(ref=ref, warped=warped)
    C = ref.shape[1]
    if not isinstance(groups, int) or groups < 1 or C % groups:
        raise ValueError(f"groups: expected a positive divisor of C={C}, got {groups!r}")
    prod = rearrange(ref[:, :, None] * warped, "b (g c) d h w -> b g c d h w", g=groups)
    return prod.mean(2)
