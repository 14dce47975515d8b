"""Depth-map metrics exactly as the A-TVSNet release computes them (paper Table 1)."""

from __future__ import annotations

import torch

from .checks import DTypeError, check_floating, check_shapes

__all__ = ["depth_metrics", "METRIC_NAMES"]

#: The paper's Table 1 metrics, in its column order.
METRIC_NAMES = ("L1", "L1_inv", "L1_rel", "sc_inv", "inlier_1", "inlier_3", "inlier_5", "inlier_10")
_LIMIT = 1e10  # a depth counts in (_LOW, _LIMIT), so every metric is finite in float32
_LOW = 1e-8


def depth_metrics(
    pred_depth: torch.Tensor, gt_depth: torch.Tensor, mask: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """Per-image depth metrics with the release's definitions.

    Convention:
        A pixel counts when ``1e-8 < gt < 1e10`` and ``1e-8 < pred < 1e10`` (NaN and
        denormal-small predictions are invalid: their inverse would overflow) and ``mask`` is
        true; so every metric is finite. With ``e = log(gt) - log(pred)``:

        * ``L1 = mean|gt - pred|``, ``L1_inv = mean|1/gt - 1/pred|``,
          ``L1_rel = mean(|gt - pred| / gt)``;
        * ``sc_inv = sqrt(mean(e^2) - mean(e)^2)`` (Eigen et al.);
        * ``inlier_k = 100 * mean(|gt - pred| < k * delta or gt == pred)`` for ``k`` in 1, 3,
          5, 10, with ``delta = (max(gt) - min(gt)) / 100`` over the image's valid ground truth
          (``1e-8 < gt < 1e10`` and ``mask``), in percent: an exact prediction is an inlier
          also where the ground truth is constant (``delta = 0``);
        * also ``rmse``, ``rmse_inv``, ``log_mae = mean|e|``, ``log_rmse = sqrt(mean(e^2))``,
          ``sq_rel = mean((gt - pred)^2 / gt^2)`` (the release divides by ``gt^2``).

        An image with no valid pixel gets 0 for every metric and ``valid_pixels = 0``;
        average only over images with ``valid_pixels > 0``. Empty inputs are fine: ``B = 0``
        gives ``(0,)`` tensors, ``H = 0`` or ``W = 0`` images without valid pixels.
        The sums are accumulated in float64 (on devices that have it) and the results
        returned in float32 for float16 / bfloat16 / float32 depths, else in the inputs' dtype.

    Args:
        pred_depth: ``(B, 1, H, W)`` or ``(B, H, W)`` predicted depth.
        gt_depth: same shape, ground-truth depth (0 or non-finite = unknown).
        mask: optional bool, same shape: pixels to evaluate.

    Returns:
        ``{name: (B,) tensor}`` for the names above plus ``valid_pixels``.

    Example:
        >>> gt = torch.tensor([[[1.0, 2.0], [3.0, 4.0]]])
        >>> m = depth_metrics(gt * 1.1, gt)
        >>> round(m["L1_rel"].item(), 6), m["valid_pixels"].item()
        (0.1, 4.0)
    """
    pattern = "B 1 H W" if pred_depth.ndim == 4 else "B H W"
    specs = {"pred_depth": (pred_depth, pattern), "gt_depth": (gt_depth, pattern)}
    if mask is not None:
        if mask.dtype != torch.bool:
            raise DTypeError(f"mask: expected a bool tensor, got dtype {mask.dtype}")
        specs["mask"] = (mask, pattern)
    check_shapes(specs)
    check_floating(pred_depth=pred_depth, gt_depth=gt_depth)
    result = torch.promote_types(pred_depth.dtype, torch.float32)  # half precision: sums overflow
    work = (
        torch.float32 if pred_depth.device.type == "mps" else torch.float64
    )  # squares of 1e10 and 1e8
    pred, gt = pred_depth.flatten(1).to(work), gt_depth.flatten(1).to(work)  # (B, P)
    if pred.shape[1] == 0:  # H or W = 0: one invalid pixel per image keeps every reduction defined
        pred, gt = pred.new_zeros(pred.shape[0], 1), gt.new_zeros(gt.shape[0], 1)
        mask = None
    gt_ok = (gt > _LOW) & (gt < _LIMIT)
    if mask is not None:
        gt_ok = gt_ok & mask.flatten(1)
    ok = gt_ok & (pred > _LOW) & (pred < _LIMIT)  # NaN compares False: invalid
    one = torch.ones_like(gt)
    g = torch.where(ok, gt, one)
    p = torch.where(ok, pred, one)
    n = ok.sum(1).to(gt.dtype)
    n_safe = n.clamp_min(1)

    def mean(x: torch.Tensor) -> torch.Tensor:
        return torch.where(ok, x, torch.zeros_like(x)).sum(1) / n_safe

    diff = (g - p).abs()
    inv = (1 / g - 1 / p).abs()
    e = g.log() - p.log()
    out = {
        "L1": mean(diff),
        "L1_inv": mean(inv),
        "L1_rel": mean(diff / g),
        "sc_inv": (mean(e * e) - mean(e) ** 2).clamp_min(0).sqrt(),
    }
    inf = torch.full_like(gt, float("inf"))
    gt_max = torch.where(gt_ok, gt, -inf).amax(1, keepdim=True)
    gt_min = torch.where(gt_ok, gt, inf).amin(1, keepdim=True)
    delta = torch.where(
        gt_ok.any(1, keepdim=True), (gt_max - gt_min) / 100, torch.zeros_like(gt_max)
    )
    for k in (1, 3, 5, 10):
        out[f"inlier_{k}"] = 100 * mean(((diff < k * delta) | (diff == 0)).to(gt.dtype))
    out.update(
        rmse=mean(diff * diff).sqrt(),
        rmse_inv=mean(inv * inv).sqrt(),
        log_mae=mean(e.abs()),
        log_rmse=mean(e * e).sqrt(),
        sq_rel=mean(diff * diff / (g * g)),
        valid_pixels=n,
    )
    return {name: value.to(result) for name, value in out.items()}
