"""Self-supervised multi-view losses: depth from calibrated images alone (no ground truth).

Three terms, each built from mvsgeom's exact, masked warps and Kornia's image losses:

* :func:`photometric_reconstruction`: the reference rebuilt from every source warped by the
  predicted reference disparity (:func:`mvsgeom.warp_by_disparity`), scored per pixel by
  ``alpha * (1 - SSIM) / 2 + (1 - alpha) * |warped - ref|`` (``kornia.metrics.ssim``; the L1
  part is the paper's ``e_p``, Eq. 5), the minimum over sources taken per pixel (a pixel
  occluded in one source is usually seen by another), and optionally auto-masked where the
  unwarped source already explains the reference as well (static scene / no parallax there);
* :func:`geometric_consistency`: per-view predictions must describe one 3-D surface: the
  paper's ``e_g`` (Eq. 6, through :func:`mvsgeom.geometric_error`, which rescales the source
  map into the reference camera, Eq. 3) made relative and bounded, ``e_g / (2 d_ref + e_g)``;
* :func:`disparity_smoothness`: Kornia's edge-aware ``inverse_depth_smoothness_loss`` of the
  disparity divided by its mean (scale-free, so it cannot shrink the depth).

:func:`self_supervised_loss` weights and combines them over a set of views, every predicted
view in turn the reference.

Convention:
    Every map comes with a bool mask; invalid entries (no estimate, out of the source image,
    behind a camera, all sources invalid, auto-masked) are 0 and pass no gradient. Reductions
    are masked means; an all-invalid input gives a loss of exactly 0.
"""

from __future__ import annotations

import dataclasses

import torch
from kornia.losses import inverse_depth_smoothness_loss
from kornia.metrics import ssim

from .checks import (
    ShapeError,
    check_floating,
    check_intrinsics,
    check_rigid,
    check_shapes,
    disabled,
)
from .camera import relative_pose_unchecked
from .consistency import geometric_error
from .warp import warp_by_disparity

__all__ = [
    "photometric_reconstruction",
    "geometric_consistency",
    "disparity_smoothness",
    "self_supervised_loss",
    "SelfSupervisedLoss",
]


def _appearance(a: torch.Tensor, b: torch.Tensor, alpha: float, window_size: int) -> torch.Tensor:
    """``alpha (1 - SSIM) / 2 + (1 - alpha) L1``, channel mean: ``(B, 1, H, W)``."""
    l1 = (a - b).abs().mean(1, keepdim=True)
    if alpha == 0:
        return l1
    dssim = ((1 - ssim(a, b, window_size)) / 2).clamp(0, 1).mean(1, keepdim=True)
    return alpha * dssim + (1 - alpha) * l1


_TIE = 1e-6  # an identity warp within this of the best warp "explains the pixel as well"


def _masked_min(err: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel minimum over dim 1 of the valid entries; ``(B, 1, H, W)`` and its mask."""
    big = torch.full_like(err, 1e4)  # appearance errors are <= 1 + the image range
    best = torch.where(mask, err, big).amin(1, keepdim=True)
    any_ok = mask.any(1, keepdim=True)
    return torch.where(any_ok, best, torch.zeros_like(best)), any_ok


def photometric_reconstruction(
    ref: torch.Tensor,
    sources: torch.Tensor,
    disparity_ref: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    alpha: float = 0.85,
    window_size: int = 3,
    auto_mask: bool = False,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel photometric loss of the reference rebuilt from N sources by its disparity.

    For each source ``n``: ``w_n = src_n(pi_n(u, d_ref(u)))`` (:func:`mvsgeom.warp_by_disparity`)
    and ``e_n = alpha (1 - SSIM(w_n, ref)) / 2 + (1 - alpha) |w_n - ref|`` (channel mean;
    ``kornia.metrics.ssim`` with a Gaussian ``window_size`` window). The loss is ``min_n e_n``
    over the sources valid at that pixel. With ``auto_mask``, pixels where some *unwarped*
    source has an error within ``1e-6`` of that minimum or below are dropped (they carry no parallax signal).

    Args:
        ref: ``(B, C, H, W)`` reference image.
        sources: ``(B, N, C, Hs, Ws)`` source images (``auto_mask`` needs ``Hs, Ws = H, W``).
        disparity_ref: ``(B, 1, H, W)`` predicted reference disparity (``<= 0``: none).
        K_ref: ``(B, 3, 3)``; K_src: ``(B, N, 3, 3)``; src_T_ref: ``(B, N, 4, 4)``.
        alpha: weight of the SSIM term in ``[0, 1]``.
        window_size: odd SSIM window side.
        auto_mask: drop pixels an identity warp explains as well.
        mode: sampling, ``"bilinear"`` or ``"nearest"``.

    Returns:
        ``loss`` ``(B, 1, H, W)`` (0 where invalid) and ``mask`` ``(B, 1, H, W)`` bool.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> img = torch.rand(1, 3, 24, 32)
        >>> loss, mask = photometric_reconstruction(img, img[:, None], torch.ones(1, 1, 24, 32),
        ...                                         K, K[:, None], torch.eye(4)[None, None])
        >>> bool(loss.abs().max() < 1e-4), bool(mask.all())  # identity pose: exact reconstruction
        (True, True)
    """
    dims = check_shapes({
        "ref": (ref, "B C H W"), "sources": (sources, "B N C Hs Ws"), "disparity_ref": (disparity_ref, "B 1 H W"),
        "K_ref": (K_ref, "B 3 3"), "K_src": (K_src, "B N 3 3"), "src_T_ref": (src_T_ref, "B N 4 4"),
    })  # fmt: skip
    check_floating(ref=ref, sources=sources)
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha: expected a weight in [0, 1], got {alpha}")
    if window_size < 1 or window_size % 2 == 0:
        raise ValueError(f"window_size: expected an odd positive integer, got {window_size}")
    if auto_mask and (dims["Hs"], dims["Ws"]) != (dims["H"], dims["W"]):
        raise ShapeError(
            f"sources: auto_mask needs sources of the reference's size {(dims['H'], dims['W'])}, "
            f"got {(dims['Hs'], dims['Ws'])}"
        )
    errs, masks = [], []
    for n in range(dims["N"]):
        warped, m = warp_by_disparity(
            sources[:, n], disparity_ref, K_ref, K_src[:, n], src_T_ref[:, n], mode=mode
        )
        e = _appearance(warped.to(ref.dtype), ref, alpha, window_size)  # (B, 1, H, W)
        errs.append(torch.where(m, e, torch.zeros_like(e)))
        masks.append(m)
    loss, mask = _masked_min(torch.cat(errs, 1), torch.cat(masks, 1))  # (B, 1, H, W)
    if auto_mask:
        with torch.no_grad():
            identity = torch.cat(
                [_appearance(sources[:, n], ref, alpha, window_size) for n in range(dims["N"])], 1
            )
            mask = mask & (loss.detach() + _TIE < identity.amin(1, keepdim=True))
    return torch.where(mask, loss, torch.zeros_like(loss)), mask


def geometric_consistency(
    disparity_ref: torch.Tensor,
    disparity_src: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor,
    src_T_ref: torch.Tensor,
    *,
    mode: str = "nearest",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Relative, bounded disagreement of two views' disparity maps, on the reference grid.

    ``r = e_g / (2 d_ref + e_g)`` with ``e_g = |d*_src(pi_src(u, d_ref(u))) - d_ref(u)|``
    (:func:`mvsgeom.geometric_error`, paper Eq. 6). ``r`` is in ``[0, 1)``, 0 iff the maps
    agree, scale-free (multiplying the scene by a constant leaves it unchanged), and equal to
    ``|d* - d| / (d* + d)`` where ``d* >= d``; its bound keeps occlusions from dominating.

    Args:
        disparity_ref: ``(B, 1, H, W)``; disparity_src: ``(B, 1, Hs, Ws)``.
        K_ref, K_src: ``(B, 3, 3)``; src_T_ref: ``(B, 4, 4)``.
        mode: sampling of the source map, ``"nearest"`` or ``"bilinear"``.

    Returns:
        ``r`` ``(B, 1, H, W)`` (0 where invalid) and ``mask`` ``(B, 1, H, W)`` bool.

    Example:
        >>> K = torch.tensor([[[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]])
        >>> d = torch.full((1, 1, 24, 32), 0.5)
        >>> r, m = geometric_consistency(d, 1.5 * d, K, K, torch.eye(4)[None])  # e_g = 0.25
        >>> round(float(r[0, 0, 3, 4]), 6), bool(m.all())
        (0.2, True)
    """
    e, mask = geometric_error(disparity_ref, disparity_src, K_ref, K_src, src_T_ref, mode=mode)
    den = torch.where(mask, 2 * disparity_ref + e, torch.ones_like(e))
    r = e / den
    return torch.where(mask, r, torch.zeros_like(r)), mask


def disparity_smoothness(disparity: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of ``disparity / mean(disparity)`` (Kornia's
    ``inverse_depth_smoothness_loss``): ``mean |dx d'| exp(-|dx I|) + mean |dy d'| exp(-|dy I|)``.

    The mean is over each item's valid pixels (``> 0`` and finite); invalid pixels are set to
    that mean (no gradient reaches them). Dividing by the mean makes the term scale-free.

    Args:
        disparity: ``(B, 1, H, W)``.
        image: ``(B, C, H, W)`` guiding image.

    Returns:
        A scalar tensor.

    Example:
        >>> img = torch.rand(1, 3, 8, 8)
        >>> flat = disparity_smoothness(torch.full((1, 1, 8, 8), 0.3), img)
        >>> ramp = torch.linspace(0.2, 0.4, 8).expand(1, 1, 8, 8)
        >>> float(flat), bool(disparity_smoothness(ramp, img) > 0)
        (0.0, True)
        >>> bool(torch.isclose(disparity_smoothness(ramp, img), disparity_smoothness(7 * ramp, img)))
        True
    """
    check_shapes({"disparity": (disparity, "B 1 H W"), "image": (image, "B C H W")})
    check_floating(disparity=disparity, image=image)
    ok = torch.isfinite(disparity) & (disparity > 0)
    clean = torch.where(ok, disparity, torch.zeros_like(disparity))
    count = ok.sum((1, 2, 3), keepdim=True)
    mean = clean.sum((1, 2, 3), keepdim=True) / count.clamp_min(1)
    safe_mean = torch.where(count > 0, mean, torch.ones_like(mean))
    normalised = torch.where(ok, clean / safe_mean, torch.ones_like(clean))
    return inverse_depth_smoothness_loss(normalised, image)


@dataclasses.dataclass(frozen=True)
class SelfSupervisedLoss:
    """The combined objective and its parts (all scalar tensors).

    Attributes:
        total: ``photometric_weight * photometric + geometric_weight * geometric
            + smoothness_weight * smoothness``.
        photometric, geometric, smoothness: the masked means of each term.
        valid_fraction: share of reference pixels with a valid photometric term.
    """

    total: torch.Tensor
    photometric: torch.Tensor
    geometric: torch.Tensor
    smoothness: torch.Tensor
    valid_fraction: torch.Tensor


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return torch.where(mask, x, torch.zeros_like(x)).sum() / mask.sum().clamp_min(1)


def _below_percentile(
    ref, sources, disparity, K_ref, K_src, src_T_ref, q, alpha, window_size
) -> torch.Tensor:
    """``(B, 1, H, W)`` bool: pixels whose photometric error at ``disparity`` is at or below the
    ``q``-th percentile of that image's valid errors (invalid ones count as kept: masked anyway)."""
    with torch.no_grad():
        err, valid = photometric_reconstruction(
            ref,
            sources,
            disparity.detach(),
            K_ref,
            K_src,
            src_T_ref,
            alpha=alpha,
            window_size=window_size,
        )
        keep = torch.ones_like(valid)
        for b in range(err.shape[0]):
            e = err[b][valid[b]]
            if e.numel():
                keep[b] = ~valid[b] | (err[b] <= torch.quantile(e.float(), q / 100.0).to(err.dtype))
    return keep


def self_supervised_loss(
    images: torch.Tensor,
    disparities: torch.Tensor,
    K: torch.Tensor,
    cam_T_world: torch.Tensor,
    *,
    photometric_weight: float = 1.0,
    geometric_weight: float = 0.5,
    smoothness_weight: float = 1e-3,
    alpha: float = 0.85,
    window_size: int = 3,
    auto_mask: bool = True,
    initial_disparities: torch.Tensor | None = None,
    outlier_percentile: float | None = None,
    outlier_prior_weight: float = 0.0,
) -> SelfSupervisedLoss:
    """The self-supervised multi-view objective over V views, every predicted view the reference.

    For each of the first P views ``p`` (those with a predicted map in ``disparities``) with the
    other V - 1 views as its sources:

    * photometric: :func:`photometric_reconstruction` of view ``p`` (min over sources,
      optionally auto-masked), masked mean over pixels and views;
    * geometric: :func:`geometric_consistency` of view ``p``'s map against every other
      predicted view's map (needs P >= 2; 0 otherwise), masked mean;
    * smoothness: :func:`disparity_smoothness` of view ``p``'s map guided by its image, mean.

    Robust residual mask (``outlier_percentile``, needs ``initial_disparities``, the starting
    prediction, e.g. of the frozen pre-adaptation model): the photometric error of view ``p``
    is computed once more at its initial disparity (no gradient), and the pixels whose error
    there is above that view's ``outlier_percentile``-th percentile (over its valid pixels) are
    dropped from the photometric term: pixels the sources do not show truthfully (occluded,
    untextured, specular) are those that fit badly even at a good starting depth, and
    minimising their error mostly drags them to a wrong depth. ``outlier_prior_weight`` then
    adds (to ``total`` only) ``w * mean(dropped * |d - d0|) / mean(d0)`` per view (mean over
    all pixels), holding the dropped pixels at their starting disparity ``d0``, since the
    photometric term no longer constrains them and the SSIM window, smoothness and
    geometric terms still move them.

    ``total = photometric_weight * photometric + geometric_weight * geometric +
    smoothness_weight * smoothness``. The defaults follow Monodepth2 (``alpha = 0.85``, 3x3
    SSIM, auto-mask, smoothness ``1e-3``) and SC-SfMLearner (geometric ``0.5``).

    Args:
        images: ``(B, V, C, H, W)`` images, V >= 2.
        disparities: ``(B, P, 1, H, W)`` predicted disparities of views ``0 .. P-1``, 1 <= P <= V.
        K: ``(B, V, 3, 3)``; cam_T_world: ``(B, V, 4, 4)`` world to camera.
        photometric_weight, geometric_weight, smoothness_weight: non-negative weights.
        alpha, window_size, auto_mask: see :func:`photometric_reconstruction`.
        initial_disparities: ``(B, P, 1, H, W)`` starting disparities (only read with
            ``outlier_percentile``).
        outlier_percentile: in ``(0, 100]``; None: no robust mask.
        outlier_prior_weight: non-negative weight of the prior on the dropped pixels.

    Returns:
        :class:`SelfSupervisedLoss` (scalars; ``total`` is what to minimise).

    Example:
        >>> K = torch.tensor([[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]).expand(1, 2, 3, 3)
        >>> T = torch.eye(4).repeat(1, 2, 1, 1); T[0, 1, 0, 3] = -0.1  # source 0.1 to the right
        >>> x = torch.arange(32.0)
        >>> ref = (0.5 + 0.4 * torch.sin(x / 2)).expand(1, 3, 24, 32)
        >>> src = (0.5 + 0.4 * torch.sin((x + 2) / 2)).expand(1, 3, 24, 32)  # shifted by 2 px
        >>> images = torch.stack([ref, src], 1)
        >>> def loss(d): return self_supervised_loss(images, torch.full((1, 1, 1, 24, 32), d), K, T).total
        >>> bool(loss(0.5) < loss(0.4)) and bool(loss(0.5) < loss(0.6))  # 40 * 0.1 * 0.5 = 2 px
        True
    """
    dims = check_shapes({
        "images": (images, "B V C H W"), "disparities": (disparities, "B P 1 H W"),
        "K": (K, "B V 3 3"), "cam_T_world": (cam_T_world, "B V 4 4"),
    })  # fmt: skip
    check_floating(images=images, disparities=disparities, K=K, cam_T_world=cam_T_world)
    V, P = dims["V"], dims["P"]
    if V < 2:
        raise ShapeError(f"images: need at least 2 views (a reference and a source), got V={V}")
    if P > V:
        raise ShapeError(f"disparities: {P} predicted views for {V} images")
    for name, w in (
        ("photometric_weight", photometric_weight),
        ("geometric_weight", geometric_weight),
        ("smoothness_weight", smoothness_weight),
        ("outlier_prior_weight", outlier_prior_weight),
    ):
        if not w >= 0:
            raise ValueError(f"{name}: expected a non-negative weight, got {w}")
    if outlier_percentile is not None:
        if not 0.0 < outlier_percentile <= 100.0:
            raise ValueError(
                f"outlier_percentile: expected a percentile in (0, 100], got {outlier_percentile}"
            )
        if initial_disparities is None:
            raise ValueError(
                "initial_disparities: needed with outlier_percentile (the starting prediction)"
            )
        if tuple(initial_disparities.shape) != tuple(disparities.shape):
            raise ShapeError(
                f"initial_disparities: expected the shape of disparities {tuple(disparities.shape)}, "
                f"got {tuple(initial_disparities.shape)}"
            )
    check_intrinsics(K=K)
    check_rigid(cam_T_world=cam_T_world)
    with disabled():  # validated once here: the per-pair ops below skip their value checks
        return _self_supervised_loss(
            images, disparities, K, cam_T_world, P, V, alpha, window_size, auto_mask,
            initial_disparities, outlier_percentile, outlier_prior_weight,
            photometric_weight, geometric_weight, smoothness_weight,
        )  # fmt: skip


def _self_supervised_loss(
    images, disparities, K, cam_T_world, P, V, alpha, window_size, auto_mask,
    initial_disparities, outlier_percentile, outlier_prior_weight,
    photometric_weight, geometric_weight, smoothness_weight,
) -> SelfSupervisedLoss:  # fmt: skip
    photo, photo_mask, geo, geo_mask, smooth, prior = [], [], [], [], [], []
    for p in range(P):
        others = [n for n in range(V) if n != p]
        src_T_ref = torch.stack(
            [relative_pose_unchecked(cam_T_world[:, p], cam_T_world[:, n]) for n in others], 1
        )
        loss, mask = photometric_reconstruction(
            images[:, p], images[:, others], disparities[:, p], K[:, p], K[:, others], src_T_ref,
            alpha=alpha, window_size=window_size, auto_mask=auto_mask,
        )  # fmt: skip
        if outlier_percentile is not None:
            below = _below_percentile(
                images[:, p],
                images[:, others],
                initial_disparities[:, p],
                K[:, p],
                K[:, others],
                src_T_ref,
                outlier_percentile,
                alpha,
                window_size,
            )
            if outlier_prior_weight > 0:
                d0 = initial_disparities[:, p].detach()
                scale = _masked_mean(d0, d0 > 0).clamp_min(1e-12)
                drop = mask & ~below
                prior.append(
                    torch.where(drop, (disparities[:, p] - d0).abs(), torch.zeros_like(d0)).mean()
                    / scale
                )
            mask = mask & below
            loss = torch.where(mask, loss, torch.zeros_like(loss))
        photo.append(loss)
        photo_mask.append(mask)
        for j, n in enumerate(others):
            if n < P:
                r, m = geometric_consistency(
                    disparities[:, p], disparities[:, n], K[:, p], K[:, n], src_T_ref[:, j]
                )
                geo.append(r)
                geo_mask.append(m)
        smooth.append(disparity_smoothness(disparities[:, p], images[:, p]))
    photometric = _masked_mean(torch.cat(photo, 1), torch.cat(photo_mask, 1))
    zero = photometric.new_zeros(())
    geometric = _masked_mean(torch.cat(geo, 1), torch.cat(geo_mask, 1)) if geo else zero
    smoothness = torch.stack(smooth).mean()
    total = (
        photometric_weight * photometric
        + geometric_weight * geometric
        + smoothness_weight * smoothness
    )
    if prior:
        total = total + outlier_prior_weight * torch.stack(prior).mean()
    valid = torch.cat(photo_mask, 1).to(photometric.dtype).mean()
    return SelfSupervisedLoss(total, photometric, geometric, smoothness, valid)
