"""Visual hull over the reference frustum from per-view disparity maps (paper Eq. 7)."""

from __future__ import annotations

import torch

from .checks import (
    check_choice,
    check_floating,
    check_intrinsics,
    check_rigid,
    check_shapes,
    full_precision,
)
from .disparity import usable as valid_disparity
from .disparity import valid_planes
from .camera import relative_pose_unchecked
from .projection import project, ray_terms
from .warp import sample_rescaled

__all__ = ["visual_hull"]


@full_precision
def visual_hull(
    planes: torch.Tensor,
    disparities: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    invalid: str = "ignore",
    temperature: float | None = None,
    mode: str = "nearest",
) -> torch.Tensor:
    """Fraction of views that put each reference voxel ``(u, d_i)`` on or behind their surface.

    ``H(u, d_i) = mean_n step(d*_n(pi_n(u, d_i)) - d_i)`` over all ``V`` views (view 0 the
    reference, for which ``pi_0(u, d_i) = u``), where ``d*_n`` is view ``n``'s map
    rescaled into the reference camera (:func:`mvsgeom.rescale_disparity`) and
    ``step(x) = 1`` for ``x >= 0``. For one view, ``H`` is a step along every ray: 0 in front
    of the surface, 1 from the surface on.

    Convention:
        A view *sees* a voxel when the voxel projects in front of it, inside its image, onto
        a pixel with an estimate. ``invalid="ignore"`` averages over the views that see the
        voxel (0 if none does); ``invalid="carve"`` averages over all ``V`` views, counting a
        view that does not see the voxel as 0 (the authors' release). With ``"carve"`` the
        set ``{H == 1}`` (the intersection of all views' cones) can only shrink as views are
        added. A ``temperature`` ``t`` replaces the step by ``sigmoid(x / t)``, which is
        differentiable with respect to the disparities.

    Args:
        planes: ``(B, D)`` reference disparity planes.
        disparities: ``(B, V, 1, H, W)`` per-view disparity maps, view 0 the reference.
        K: ``(B, V, 3, 3)`` intrinsics of the maps' grids.
        cam_T_world: ``(B, V, 4, 4)`` world-to-camera transforms.
        invalid: ``"ignore"`` or ``"carve"``.
        temperature: ``None`` (hard step) or a positive float in disparity units.
        mode: sampling of the views' maps, ``"nearest"`` or ``"bilinear"``.

    Returns:
        ``(B, 1, D, H, W)`` in ``[0, 1]``; 0 on every negative or non-finite plane (no
        hypothesis there), as :func:`mvsgeom.plane_sweep` masks them.

    Raises:
        ValueError: for NaN/inf, singular or non-pinhole ``K`` and non-rigid
            ``cam_T_world`` (naming the argument and the ``(b, v)`` of the first bad matrix).

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]]).expand(1, 2, 3, 3)
        >>> T = torch.eye(4).expand(1, 2, 4, 4)
        >>> maps = torch.full((1, 2, 1, 24, 32), 0.5)
        >>> hull = visual_hull(torch.linspace(0.1, 0.9, 9)[None], maps, K, T)
        >>> hull[0, 0, :, 0, 0]
        tensor([1., 1., 1., 1., 1., 0., 0., 0., 0.])
    """
    dims = check_shapes(
        {
            "planes": (planes, "B D"),
            "disparities": (disparities, "B V 1 H W"),
            "K": (K, "B V 3 3"),
            "cam_T_world": (cam_T_world, "B V 4 4"),
        }
    )
    check_floating(planes=planes, disparities=disparities, K=K, cam_T_world=cam_T_world)
    check_intrinsics(K=K)
    check_rigid(cam_T_world=cam_T_world)
    check_choice("invalid", invalid, ("ignore", "carve"))
    check_choice("mode", mode, ("nearest", "bilinear"))
    if temperature is not None and not temperature > 0:
        raise ValueError(f"temperature: expected None or a positive float, got {temperature!r}")
    B, V, _, H, W = disparities.shape
    D = dims["D"]
    usable = valid_planes(planes)[..., None]  # (B, D, 1)
    # negative / non-finite planes are no hypotheses: 0 in every view, and no NaN through step()
    d_i = torch.where(usable, planes[..., None], torch.zeros_like(planes[..., None]))[
        ..., None
    ]  # (B, D, 1, 1)

    def step(x: torch.Tensor) -> torch.Tensor:
        return (x >= 0).to(x.dtype) if temperature is None else torch.sigmoid(x / temperature)

    # the reference view: pi_0(u, d_i) = u and d*_0 = d_ref
    d_ref = disparities[:, 0]
    ok = valid_disparity(d_ref) & usable[..., None]  # (B, D, H, W)
    d_clean = torch.where(ok, d_ref, torch.zeros_like(d_ref))
    total = torch.where(ok, step(d_clean - d_i), torch.zeros_like(d_clean))  # (B, D, H, W)
    count = ok.to(planes.dtype)
    for n in range(1, V):  # streams over views: one (B, D, H, W) sample alive at a time
        n_T_ref = relative_pose_unchecked(cam_T_world[:, 0], cam_T_world[:, n])  # checked above
        Au, b = ray_terms(K[:, 0], K[:, n], n_T_ref, H, W)
        xy, _, front = project(Au, b, planes[..., None], usable)  # (B, D, H*W, 2)
        s, seen = sample_rescaled(
            disparities[:, n], xy, front, K[:, 0], K[:, n], n_T_ref, mode=mode
        )
        s, seen = s[:, 0].reshape(B, D, H, W), seen.reshape(B, D, H, W)
        total = total + torch.where(seen, step(s - d_i), torch.zeros_like(s))
        count = count + seen.to(count.dtype)
    if invalid == "carve":
        hull = total / V
    else:
        hull = torch.where(count > 0, total / count.clamp_min(1), torch.zeros_like(total))
    return hull[:, None]
