"""From a :class:`~atvsnet.data.scene.Scene` to the network's inputs, one rule for training,
evaluation, prediction and the demo.

* **Size**: the network takes H and W divisible by 32. :func:`network_size` picks the size
  (the nearest multiples of 32, or a requested size); ``atvsnet.data.transforms.resize_scene``
  resizes images bilinearly (``align_corners=False``, antialiased when shrinking), the
  intrinsics with ``mvsgeom.scale_intrinsics`` (the same area pixel-centre rule,
  ``x' = s (x + 0.5) - 0.5``) and ground-truth depth with ``nearest-exact``.
* **Photometry**: ``atvsnet.data.augment.standardize_images`` per image (zero mean, unit
  standard deviation over pixels and channels), as the authors' release does.
* **Planes**: ``atvsnet.data.planes.planes_from_range``, ``D`` planes uniform in disparity
  from ``d_min`` to ``d_max`` (both included) of the reference view's ``disparity_range``; a
  plane protocol (``atvsnet.data.planes.with_plane_range``) sets that range first.
* **Batching**: :func:`collate` stacks scenes into ``(B, V, ...)`` tensors.

This module does no geometry itself.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch

from atvsnet.data.augment import standardize_images as standardize
from atvsnet.data.planes import planes_from_range
from atvsnet.data.scene import Scene
from atvsnet.data.transforms import resize_scene

MULTIPLE = 32

__all__ = ["MULTIPLE", "Batch", "network_size", "collate", "parse_size", "resize_scene", "standardize"]


def parse_size(text: str | None) -> tuple[int, int] | None:
    """``"64x96"`` -> ``(64, 96)`` (H x W); None stays None.

    Raises:
        ValueError: not ``HxW`` with positive integers.

    Example:
        >>> parse_size("64x96")
        (64, 96)
    """
    if text is None:
        return None
    try:
        h, w = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"size must be HxW (e.g. 64x96), got {text!r}") from None
    if h < 1 or w < 1:
        raise ValueError(f"size must be positive, got {text!r}")
    return h, w


def network_size(size: tuple[int, int], requested: tuple[int, int] | None = None,
                 *, max_side: int | None = None) -> tuple[int, int]:
    """The input size the network runs at for an image of ``size = (H, W)``.

    ``requested`` (each side a multiple of 32) wins; otherwise each side is rounded to the
    nearest multiple of 32 (at least 32), after scaling the image down so that its longer side
    is at most ``max_side`` (keeping the aspect ratio).

    Raises:
        ValueError: a requested side is not a positive multiple of 32.

    Example:
        >>> network_size((480, 640)), network_size((480, 640), max_side=320)
        ((480, 640), (256, 320))
    """
    if requested is not None:
        h, w = requested
        if h < MULTIPLE or w < MULTIPLE or h % MULTIPLE or w % MULTIPLE:
            raise ValueError(f"size: both sides must be positive multiples of {MULTIPLE}, got {h}x{w}")
        return int(h), int(w)
    H, W = size
    s = 1.0 if max_side is None else min(1.0, max_side / max(H, W))
    return tuple(max(MULTIPLE, int(round(x * s / MULTIPLE)) * MULTIPLE) for x in (H, W))  # type: ignore[return-value]


@dataclasses.dataclass
class Batch:
    """Network inputs and targets of B samples (view 0 the reference).

    Attributes:
        images: ``(B, V, 3, H, W)`` standardised images.
        K: ``(B, V, 3, 3)``.
        cam_T_world: ``(B, V, 4, 4)``.
        planes: ``(B, D)``.
        depth: ``(B, 1, H, W)`` reference ground-truth depth (0 = unknown), or None.
        sources: where each sample came from.
    """

    images: torch.Tensor
    K: torch.Tensor
    cam_T_world: torch.Tensor
    planes: torch.Tensor
    depth: torch.Tensor | None
    sources: list[str]

    def to(self, device: torch.device | str) -> Batch:
        """Every tensor moved to ``device`` (non-blocking where possible)."""
        mv = lambda t: None if t is None else t.to(device, non_blocking=True)  # noqa: E731
        return Batch(mv(self.images), mv(self.K), mv(self.cam_T_world), mv(self.planes), mv(self.depth),
                     self.sources)

    @property
    def disparity(self) -> torch.Tensor | None:
        """``(B, 1, H, W)`` ground-truth disparity, 0 where the depth is unknown."""
        if self.depth is None:
            return None
        ok = torch.isfinite(self.depth) & (self.depth > 0)
        return torch.where(ok, 1 / torch.where(ok, self.depth, 1.0), 0.0)


def collate(scenes: Sequence[Scene], num_planes: int) -> Batch:
    """Stack scenes of equal size and view count into a :class:`Batch` (images standardised).

    Raises:
        ValueError: sizes or view counts differ, or a scene has no ``disparity_range``.
    """
    if not scenes:
        raise ValueError("collate: no scenes")
    shapes = {(s.num_views, *s.size) for s in scenes}
    if len(shapes) != 1:
        raise ValueError(f"collate: scenes differ in (views, H, W): {sorted(shapes)}")
    for s in scenes:
        if s.disparity_range is None:
            raise ValueError(f"collate: scene {s.source!r} has no disparity_range (pick a plane protocol)")
    images = standardize(torch.stack([s.images for s in scenes]).float())
    depth = None
    if all(s.depth is not None for s in scenes):
        depth = torch.stack([s.depth[0] for s in scenes]).float()
    rng = torch.stack([s.disparity_range[0] for s in scenes]).double()
    return Batch(
        images=images,
        K=torch.stack([s.K for s in scenes]).float(),
        cam_T_world=torch.stack([s.cam_T_world for s in scenes]).float(),
        planes=planes_from_range(rng, num_planes).float(),  # (B, D)
        depth=depth,
        sources=[str(s.source) for s in scenes],
    )
