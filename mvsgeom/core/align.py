"""Similarity alignment of two point sets (Umeyama 1991): ``dst ~ scale * R @ src + t``.

Convention: least squares over corresponding points, ``sum_i |dst_i - (s R src_i + t)|^2``,
with ``R`` a proper rotation (``det R = +1``; the reflection Umeyama's sign correction
removes). Used to compare a structure-from-motion reconstruction (any gauge: scale, rotation,
translation) with ground truth: align the camera centres, then measure.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .checks import ShapeError, check_floating, check_shapes

__all__ = ["Similarity", "similarity_align"]


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * rotation @ x + translation``.

    Attributes:
        scale: ``()`` positive.
        rotation: ``(3, 3)`` proper rotation.
        translation: ``(3,)``.
    """

    scale: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """``(N, 3) -> (N, 3)``."""
        return self.scale * points @ self.rotation.T + self.translation


def similarity_align(src: torch.Tensor, dst: torch.Tensor) -> Similarity:
    """The similarity that best maps ``src`` onto ``dst`` (Umeyama's closed form).

    Args:
        src: ``(N, 3)`` points, ``N >= 3`` not all on one line for a unique rotation.
        dst: ``(N, 3)`` corresponding points.

    Returns:
        :class:`Similarity`, dtype of the inputs. Degenerate ``src`` (all points equal) gives
        scale 0 and the identity rotation (``dst``'s centroid for every point), never NaN.

    Example:
        >>> src = torch.randn(10, 3, dtype=torch.float64)
        >>> dst = 2.5 * src @ torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64).T + 1.0
        >>> sim = similarity_align(src, dst)
        >>> round(float(sim.scale), 6), bool(torch.allclose(sim.apply(src), dst))
        (2.5, True)
    """
    check_shapes({"src": (src, "N 3"), "dst": (dst, "N 3")})
    check_floating(src=src, dst=dst)
    if src.shape[0] < 1:
        raise ShapeError(f"src: expected at least one point, got shape {tuple(src.shape)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    var_s = (a * a).sum() / src.shape[0]
    cov = b.T @ a / src.shape[0]  # (3, 3)
    U, S, Vh = torch.linalg.svd(cov)
    d = torch.ones(3, dtype=src.dtype, device=src.device)
    d[2] = torch.sign(torch.det(U) * torch.det(Vh))
    d[2] = torch.where(d[2] == 0, d.new_tensor(1.0), d[2])
    R = U @ torch.diag(d) @ Vh
    ok = var_s > 0
    scale = torch.where(
        ok, (S * d).sum() / torch.where(ok, var_s, torch.ones_like(var_s)), torch.zeros_like(var_s)
    )
    R = torch.where(ok, R, torch.eye(3, dtype=src.dtype, device=src.device))
    t = mu_d - scale * R @ mu_s
    return Similarity(scale, R, t)
