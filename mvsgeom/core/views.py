"""Choosing the source views of a reference: by ``pair.txt`` scores, by index or by baseline."""

from __future__ import annotations

import math

import torch

from .camera import relative_pose

__all__ = [
    "select_by_scores",
    "select_by_baseline",
    "select_nearest",
    "select_sources",
    "SOURCE_RULES",
]

SOURCE_RULES = ("pair", "nearest", "baseline", "order")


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


def select_by_baseline(
    cam_T_world: torch.Tensor,
    reference: int,
    num_sources: int,
    *,
    min_baseline: float = 0.0,
    max_baseline: float = math.inf,
    max_angle: float = 90.0,
) -> list[int]:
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
    V = cam_T_world.shape[0]
    ref = cam_T_world[reference].expand(V, 4, 4)
    rel = relative_pose(ref, cam_T_world)  # (V, 4, 4) src_T_ref
    base = rel[:, :3, 3].double().norm(dim=-1)
    # angle between optical axes: the z axis of the reference seen in each source
    cos = rel[:, 2, 2].double().clamp(-1, 1)
    angle = torch.rad2deg(torch.arccos(cos))
    ok = (base >= min_baseline) & (base <= max_baseline) & (angle <= max_angle)
    ok[reference] = False
    cand = [int(j) for j in torch.argsort(base, stable=True) if ok[j]]
    return cand[:num_sources]


def select_nearest(
    num_views: int, reference: int, num_sources: int, pair_scores: torch.Tensor | None
) -> list[int]:
    """``num_sources`` sources of ``reference``: best ``pair_scores`` first (if given), then, if
    the scores list too few, the nearest views by index.

    Raises:
        ValueError: the scene has fewer than ``num_sources + 1`` views.

    Example:
        >>> select_nearest(5, 2, 2, None)
        [1, 3]
        >>> select_nearest(3, 0, 1, torch.tensor([[0, 0.2, 0.9], [0, 0, 0], [0, 0, 0]]))
        [2]
    """
    if num_views < num_sources + 1:
        raise ValueError(
            f"{num_sources} sources need {num_sources + 1} views; the scene has only {num_views} views"
        )
    chosen = [] if pair_scores is None else select_by_scores(pair_scores, reference, num_sources)
    rest = sorted(
        (j for j in range(num_views) if j != reference and j not in chosen),
        key=lambda j: (abs(j - reference), j),
    )
    return chosen + rest[: num_sources - len(chosen)]


def select_sources(
    rule: str,
    reference: int,
    num_sources: int,
    *,
    cam_T_world: torch.Tensor,
    pair_scores: torch.Tensor | None = None,
    baseline: tuple[float, float] = (0.0, math.inf),
    max_angle: float = 90.0,
) -> list[int]:
    """The sources of ``reference`` by one of ``SOURCE_RULES``: ``"pair"``
    (:func:`select_by_scores`), ``"nearest"`` (:func:`select_nearest`), ``"baseline"``
    (:func:`select_by_baseline` with ``baseline = (min, max)``) or ``"order"`` (the next views
    in file order). May return fewer than ``num_sources``.

    Raises:
        ValueError: an unknown rule, or ``"pair"`` without scores.

    Example:
        >>> select_sources("order", 1, 2, cam_T_world=torch.eye(4).repeat(4, 1, 1))
        [2, 3]
    """
    if rule == "pair":
        if pair_scores is None:
            raise ValueError(
                "sources='pair' but the scene has no pair scores (use sources='baseline' or 'order')"
            )
        return select_by_scores(pair_scores, reference, num_sources)
    if rule == "nearest":
        return select_nearest(cam_T_world.shape[0], reference, num_sources, pair_scores)
    if rule == "baseline":
        return select_by_baseline(
            cam_T_world,
            reference,
            num_sources,
            min_baseline=baseline[0],
            max_baseline=baseline[1],
            max_angle=max_angle,
        )
    if rule == "order":
        return list(range(reference + 1, cam_T_world.shape[0]))[:num_sources]
    raise ValueError(f"sources must be one of {SOURCE_RULES}, got {rule!r}")
