"""Choosing the source views of a reference: by ``pair.txt`` scores or by baseline."""

from __future__ import annotations

import math

import torch

__all__ = ["select_by_scores", "select_by_baseline"]


def select_by_scores(pair_scores: torch.Tensor, reference: int, num_sources: int) -> list[int]:
    """The ``num_sources`` best-scored sources of ``reference`` (score > 0, best first).

    Args:
        pair_scores: ``(V, V)``, row = reference (``Scene.pair_scores``).
        reference: view index.
        num_sources: how many (fewer are returned when fewer are listed).

    Example:
        >>> s = torch.tensor([[0, 3.0, 1.0, 2.0], [1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
        >>> select_by_scores(s, 0, 2)
        [1, 3]
    """
    row = pair_scores[reference].double().clone()
    row[reference] = 0
    order = torch.argsort(-row, stable=True)
    return [int(j) for j in order if row[j] > 0][:num_sources]


def select_by_baseline(cam_T_world: torch.Tensor, reference: int, num_sources: int, *, min_baseline: float = 0.0,
                       max_baseline: float = math.inf, max_angle: float = 90.0) -> list[int]:
    """Sources closest to the reference among those with a baseline in ``[min, max]`` and an
    optical-axis angle below ``max_angle`` degrees (baselines from ``mvsgeom.relative_pose``).

    Args:
        cam_T_world: ``(V, 4, 4)``.
        reference: view index.
        num_sources: how many.
        min_baseline, max_baseline: baseline bounds (scene units; min excludes duplicates).
        max_angle: largest angle between the optical axes, degrees.

    Example:
        >>> T = torch.eye(4).repeat(4, 1, 1)
        >>> T[:, 0, 3] = torch.tensor([0.0, 0.3, 0.1, 0.2])
        >>> select_by_baseline(T, 0, 2, min_baseline=0.05)
        [2, 3]
    """
    import mvsgeom

    V = cam_T_world.shape[0]
    ref = cam_T_world[reference].expand(V, 4, 4)
    rel = mvsgeom.relative_pose(ref, cam_T_world)  # (V, 4, 4) src_T_ref
    base = rel[:, :3, 3].double().norm(dim=-1)
    # angle between optical axes: the z axis of the reference seen in each source
    cos = rel[:, 2, 2].double().clamp(-1, 1)
    angle = torch.rad2deg(torch.arccos(cos))
    ok = (base >= min_baseline) & (base <= max_baseline) & (angle <= max_angle)
    ok[reference] = False
    cand = [int(j) for j in torch.argsort(base, stable=True) if ok[j]]
    return cand[:num_sources]
