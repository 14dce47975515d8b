"""Attentional aggregation of per-pair volumes: AAM (paper Eq. 9-10), AttSets and mean pooling.

All three are permutation invariant over the views and reduce to the identity for one view
(a softmax over one view is 1), which makes ``ATVSNet`` with two images the two-view network.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from atvsnet.nn.config import AGGREGATIONS
from mvsgeom import check_choice


class AttentionalAggregation(nn.Module):
    """Aggregate N volumes ``{C_n}`` into one, ``sum_n softmax_n(A_n) * C_n`` (softmax over the views per
    voxel and channel; ``A_n`` of ``kind`` "aam" (paper Eq. 9) or "attsets" (Yang et al. 2018), "mean"
    without parameters: ``docs/model.md``, "Modules"). N volumes ``(B, C, D, H, W)`` (a sequence, or one
    ``(B, N, C, D, H, W)`` tensor) -> ``(B, C, D, H, W)``; one view is returned as is.

    Example:
        >>> aam = AttentionalAggregation(4, kind="aam")
        >>> volumes = [torch.rand(1, 4, 8, 6, 6) for _ in range(3)]
        >>> aam(volumes).shape
        torch.Size([1, 4, 8, 6, 6])
        >>> torch.equal(aam(volumes[:1]), volumes[0])
        True
    """

    def __init__(self, channels: int, *, kind: str = "aam"):
        super().__init__()
        check_choice("kind", kind, AGGREGATIONS)
        self.kind = kind
        c = channels  # W of f(C, W)
        self.w_self = nn.Conv3d(c, c, 3, padding=1, bias=False) if kind != "mean" else None
        self.w_others = nn.Conv3d(c, c, 3, padding=1, bias=False) if kind == "aam" else None

    def forward(self, volumes: Sequence[torch.Tensor] | torch.Tensor) -> torch.Tensor:
        volumes = list(volumes.unbind(1)) if isinstance(volumes, torch.Tensor) else list(volumes)
        if not volumes:
            raise ValueError("AttentionalAggregation needs at least one volume, got none")
        shape = volumes[0].shape
        if len(shape) != 5 or any(v.shape != shape for v in volumes):
            raise ValueError(
                f"volumes must all be (B, C, D, H, W) of one shape, got "
                f"{[tuple(v.shape) for v in volumes]}"
            )
        if len(volumes) == 1:
            return volumes[0]
        stacked = torch.stack(volumes)  # (N, B, C, D, H, W)
        if self.kind == "mean":
            return stacked.mean(0)
        flat = stacked.flatten(0, 1)  # (N B, C, D, H, W)
        scores = F.relu(self.w_self(flat)).unflatten(0, stacked.shape[:2])  # (N, B, C, D, H, W)
        if self.kind == "aam":
            others = F.relu(self.w_others(flat)).unflatten(0, stacked.shape[:2])
            scores = scores - others + others.sum(0, keepdim=True)
        dtype = torch.promote_types(scores.dtype, torch.float32)  # at least float32
        weights = torch.softmax(scores, dim=0, dtype=dtype)  # over the views
        return (weights * stacked).sum(0)  # (B, C, D, H, W)

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}"
