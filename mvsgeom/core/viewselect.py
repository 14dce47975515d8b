"""Choosing the source views of a reference, and per-view depth ranges from sparse points.

Source views of a reference by one of :data:`SOURCE_RULES` (:func:`select_sources`): by
``pair.txt`` scores, by index, by baseline, or in file order; the scores themselves from sparse
structure-from-motion points or depth maps (:func:`view_selection_scores`).

Convention of the scores (MVSNet's ``colmap2mvsnet``, Yao et al. 2018):

* the score of view ``j`` as a source for reference ``i`` sums, over the sparse points that
  both views observe, ``G(theta)``, where ``theta`` is the angle in degrees at the point
  between the rays to the two camera centres and
  ``G(theta) = exp(-(theta - theta0)^2 / (2 sigma^2))`` with ``sigma = sigma1`` for
  ``theta <= theta0`` and ``sigma2`` above (defaults 5, 1, 10: a baseline of about five
  degrees is best; smaller ones fall off fast, larger ones slowly);
* the depth range of a view takes the depths (``z`` in that camera) of the points it
  observes, in front of it: ``depth_min = margin_min * q(low)`` and
  ``depth_max = margin_max * q(high)``, ``q`` the empirical quantile (defaults 1 % and 99 %,
  margins 0.75 and 1.25, as MVSNet).

The scores are a ``(V, V)`` matrix with a zero diagonal, the layout of ``pair.txt`` (row =
reference). Points are world coordinates, extrinsics world-to-camera (OpenCV axes).
"""

from __future__ import annotations

import math

import torch
from kornia.geometry.linalg import inverse_transformation, transform_points

from .camera import relative_pose
from .checks import DTypeError, check_floating, check_shapes

__all__ = [
    "select_by_scores",
    "select_by_baseline",
    "select_nearest",
    "select_sources",
    "SOURCE_RULES",
    "view_selection_scores",
    "view_selection_scores_from_depth",
    "depth_ranges_from_points",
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


# ----------------------------------------------------------------------------------------------
# scores and depth ranges from sparse points


def score_views(
    cos: torch.Tensor, seen: torch.Tensor, theta0: float, sigma1: float, sigma2: float
) -> torch.Tensor:
    """The scores of the views of one reference: per view, the sum of ``G(theta)`` (module
    docstring) over the points it sees.

    Args:
        cos: ``(V, P)`` cosine of the angle ``theta`` at each point between the rays to the
            reference's and the view's centre.
        seen: ``(V, P)`` bool, the points that count for each view.
        theta0, sigma1, sigma2: ``G``'s best angle and its widths below / above, degrees.

    Returns:
        ``(V,)`` scores.
    """
    theta = torch.rad2deg(torch.arccos(cos))
    sigma = torch.where(theta <= theta0, theta.new_tensor(sigma1), theta.new_tensor(sigma2))
    g = torch.exp(-((theta - theta0) ** 2) / (2 * sigma**2))  # in (0, 1]
    return torch.where(seen, g, torch.zeros_like(g)).sum(-1)


def view_selection_scores(
    points: torch.Tensor,
    visibility: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    theta0: float = 5.0,
    sigma1: float = 1.0,
    sigma2: float = 10.0,
) -> torch.Tensor:
    """MVSNet's view-selection score of every (reference, source) pair (module docstring).

    Args:
        points: ``(P, 3)`` world points.
        visibility: ``(V, P)`` bool, point ``p`` observed in view ``v``.
        cam_T_world: ``(V, 4, 4)`` world-to-camera transforms.
        theta0, sigma1, sigma2: the score's best angle and its widths below / above, degrees.

    Returns:
        ``(V, V)`` scores, dtype of ``points``; symmetric, zero on the diagonal and for pairs
        that share no point (a point at a camera centre adds nothing).

    Example:
        >>> T = torch.eye(4).repeat(2, 1, 1); T[1, 0, 3] = -math.tan(math.radians(5.0))
        >>> s = view_selection_scores(torch.tensor([[0.0, 0, 1]]), torch.ones(2, 1, dtype=torch.bool), T)
        >>> round(float(s[0, 1]), 4), float(s[0, 0])  # one point seen at (almost) 5 degrees
        (1.0, 0.0)
    """
    check_shapes(
        {
            "points": (points, "P 3"),
            "visibility": (visibility, "V P"),
            "cam_T_world": (cam_T_world, "V 4 4"),
        }
    )
    check_floating(points=points, cam_T_world=cam_T_world)
    if visibility.dtype != torch.bool:
        raise DTypeError(f"visibility: expected a bool tensor, got {visibility.dtype}")
    if not (sigma1 > 0 and sigma2 > 0 and math.isfinite(theta0)):
        raise ValueError(
            f"sigma1, sigma2 must be > 0 and theta0 finite, got {sigma1}, {sigma2}, {theta0}"
        )
    centers = inverse_transformation(cam_T_world.to(points.dtype))[:, :3, 3]  # (V, 3)
    rays = centers[:, None, :] - points[None]  # (V, P, 3) from each point to each centre
    norm = rays.norm(dim=-1, keepdim=True)
    ok = visibility & (norm[..., 0] > 0)
    unit = torch.where(
        ok[..., None],
        rays / torch.where(norm > 0, norm, torch.ones_like(norm)),
        torch.zeros_like(rays),
    )
    V = cam_T_world.shape[0]
    scores = points.new_zeros(V, V)
    for i in range(V):  # O(V^2 P) time, O(V P) memory
        cos = (unit[i : i + 1] * unit).sum(-1).clamp(-1, 1)  # (V, P)
        scores[i] = score_views(cos, ok[i : i + 1] & ok, theta0, sigma1, sigma2)
    scores.fill_diagonal_(0)
    return scores


def view_selection_scores_from_depth(
    depth: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    stride: int = 16,
    rel_tol: float = 0.05,
    theta0: float = 5.0,
    sigma1: float = 1.0,
    sigma2: float = 10.0,
) -> torch.Tensor:
    """MVSNet's view-selection score with the points taken from each reference's own depth map.

    For reference ``i`` the points are its depth map's valid pixels on a ``stride`` grid,
    lifted to the world. Point ``p`` counts as seen by view ``j`` when it projects inside
    view ``j``'s image, in front of it, and, where view ``j`` has a depth there (nearest
    pixel), within ``rel_tol`` of it (so occluded points do not count). Each seen point adds
    ``G(theta)`` as in :func:`view_selection_scores`. For sequences with depth (RGB-D walks),
    where there are no sparse points, this scores baseline and overlap together instead of
    taking neighbours by index.

    Args:
        depth: ``(V, 1, H, W)`` depth, 0 = unknown.
        K: ``(V, 3, 3)`` intrinsics of the depth maps.
        cam_T_world: ``(V, 4, 4)`` world-to-camera.
        stride: grid step in pixels of the reference's points.
        rel_tol: relative depth agreement for a point to count as seen.
        theta0, sigma1, sigma2: as :func:`view_selection_scores`.

    Returns:
        ``(V, V)`` scores (row = reference), dtype of ``depth``, zero diagonal; not symmetric.

    Example:
        >>> T = torch.eye(4).repeat(3, 1, 1); T[1, 0, 3] = -0.09; T[2, 0, 3] = -0.5
        >>> K = torch.tensor([[20.0, 0, 16], [0, 20, 16], [0, 0, 1]]).repeat(3, 1, 1)
        >>> s = view_selection_scores_from_depth(torch.ones(3, 1, 32, 32), K, T, stride=4)
        >>> bool(s[0, 1] > s[0, 2] > 0), float(s[0, 0])  # ~5 degrees (the best) beats ~27
        (True, 0.0)
    """
    check_shapes(
        {"depth": (depth, "V 1 H W"), "K": (K, "V 3 3"), "cam_T_world": (cam_T_world, "V 4 4")}
    )
    check_floating(depth=depth, K=K, cam_T_world=cam_T_world)
    if stride < 1 or not rel_tol > 0:
        raise ValueError(f"stride must be >= 1 and rel_tol > 0, got {stride}, {rel_tol}")
    V, _, H, W = depth.shape
    dt = depth.dtype
    K, cam_T_world = K.to(dt), cam_T_world.to(dt)
    world_T_cam = inverse_transformation(cam_T_world)
    centers = world_T_cam[:, :3, 3]  # (V, 3)
    ys, xs = torch.meshgrid(
        torch.arange(stride // 2, H, stride, dtype=dt),
        torch.arange(stride // 2, W, stride, dtype=dt),
        indexing="ij",
    )
    pix = torch.stack(
        [xs.reshape(-1), ys.reshape(-1), torch.ones_like(xs).reshape(-1)], -1
    )  # (P, 3)
    scores = depth.new_zeros(V, V)
    for i in range(V):
        z = depth[i, 0, ys.long().reshape(-1), xs.long().reshape(-1)]
        keep = torch.isfinite(z) & (z > 0)
        if not keep.any():
            continue
        cam = (torch.linalg.solve(K[i], pix[keep].T) * z[keep]).T  # (P, 3) in camera i
        points = transform_points(world_T_cam[i : i + 1], cam[None])[0]  # (P, 3) world
        in_j = transform_points(cam_T_world, points[None].expand(V, -1, -1))  # (V, P, 3)
        zj = in_j[..., 2]
        front = zj > 1e-6
        uv = (K[:, None, :2, :] @ in_j[..., None])[..., 0] / torch.where(
            front, zj, torch.ones_like(zj)
        )[..., None]
        u, v = uv[..., 0].round(), uv[..., 1].round()
        inside = front & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        ui, vi = u.clamp(0, W - 1).long(), v.clamp(0, H - 1).long()
        dj = depth[torch.arange(V)[:, None], 0, vi, ui]  # (V, P) view j's own depth there
        agree = ~(torch.isfinite(dj) & (dj > 0)) | ((zj - dj).abs() <= rel_tol * dj)
        seen = inside & agree
        a, b = centers[:, None, :] - points[None], centers[i][None, None, :] - points[None]
        cos = ((a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1)).clamp_min(1e-12)).clamp(-1, 1)
        scores[i] = score_views(cos, seen, theta0, sigma1, sigma2)
    scores.fill_diagonal_(0)
    return scores


def depth_ranges_from_points(
    points: torch.Tensor,
    visibility: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    quantiles: tuple[float, float] = (0.01, 0.99),
    margins: tuple[float, float] = (0.75, 1.25),
) -> torch.Tensor:
    """Per-view depth range ``(depth_min, depth_max)`` from the sparse points each view sees.

    Args:
        points: ``(P, 3)`` world points.
        visibility: ``(V, P)`` bool.
        cam_T_world: ``(V, 4, 4)`` world-to-camera transforms.
        quantiles: low and high quantile of the observed depths.
        margins: factors applied to them.

    Returns:
        ``(V, 2)`` depths, dtype of ``points``; ``(0, 0)`` for a view that sees no point in
        front of it (no range: the caller must supply one).

    Example:
        >>> pts = torch.tensor([[0.0, 0, 2], [0, 0, 4], [0, 0, -1]])
        >>> depth_ranges_from_points(pts, torch.ones(1, 3, dtype=torch.bool), torch.eye(4)[None],
        ...                          quantiles=(0.0, 1.0), margins=(1.0, 1.0))
        tensor([[2., 4.]])
    """
    check_shapes(
        {
            "points": (points, "P 3"),
            "visibility": (visibility, "V P"),
            "cam_T_world": (cam_T_world, "V 4 4"),
        }
    )
    check_floating(points=points, cam_T_world=cam_T_world)
    lo_q, hi_q = (float(q) for q in quantiles)
    if not 0 <= lo_q <= hi_q <= 1:
        raise ValueError(f"quantiles: expected 0 <= low <= high <= 1, got {quantiles}")
    if not all(m > 0 and math.isfinite(m) for m in margins):
        raise ValueError(f"margins: expected positive finite factors, got {margins}")
    V = cam_T_world.shape[0]
    z = transform_points(cam_T_world.to(points.dtype), points[None].expand(V, -1, -1))[
        ..., 2
    ]  # (V, P)
    out = points.new_zeros(V, 2)
    for v in range(V):
        zs = z[v][visibility[v] & (z[v] > 0) & torch.isfinite(z[v])]
        if zs.numel():
            out[v, 0] = margins[0] * torch.quantile(zs, lo_q)
            out[v, 1] = margins[1] * torch.quantile(zs, hi_q)
    return out
