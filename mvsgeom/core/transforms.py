"""Resizing and cropping scenes with their intrinsics kept right.

Resizing uses ``F.interpolate(..., align_corners=False)`` (antialiased when shrinking), whose
pixel-centre rule is the area rule ``x' = s (x + 0.5) - 0.5`` of ``mvsgeom.scale_intrinsics``,
so the resized K is exact. Ground-truth depth cannot be interpolated across depth edges: it is
resampled with ``nearest-exact`` (the source pixel whose centre is nearest to the new pixel
centre), so after a non-integer or even-factor resize it is the depth of a point up to half a
source pixel away (the paper evaluates at 1/4 resolution the same way). Cropping shifts the
principal point and is exact.

A transform is a callable ``(scene, *, generator=None) -> Scene``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
import torch.nn.functional as F

from .camera import scale_intrinsics
from .scene import Scene

__all__ = ["resize_scene", "crop_scene", "Resize", "RandomCrop", "CenterCrop", "Compose"]


def _resize_maps(x: torch.Tensor, size: tuple[int, int], smooth: bool) -> torch.Tensor:
    if smooth and x.is_floating_point():
        shrink = size[0] < x.shape[-2] or size[1] < x.shape[-1]
        return F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=shrink)
    return F.interpolate(x.double(), size=size, mode="nearest-exact").to(x.dtype)


def resize_scene(
    scene: Scene, size: tuple[int, int] | None = None, *, scale: float | None = None
) -> Scene:
    """Resize every view to ``size = (H', W')`` (or by ``scale``), adjusting K with the area rule.

    Args:
        scene: input.
        size: new ``(H, W)``; or
        scale: a factor (``H' = round(H * scale)``).

    Example:
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> s = synthetic_scene(0, views=2, height=32, width=40, natural_textures=0)
        >>> resize_scene(s, (16, 20)).images.shape
        torch.Size([2, 3, 16, 20])
    """
    H, W = scene.size
    if (size is None) == (scale is None):
        raise ValueError("resize_scene: give exactly one of size and scale")
    if size is None:
        size = (max(1, round(H * scale)), max(1, round(W * scale)))
    size = (int(size[0]), int(size[1]))
    if size == (H, W):
        return scene
    K = scale_intrinsics(scene.K, size[1] / W, size[0] / H)
    extras = {}
    for k, v in scene.extras.items():
        extras[k] = (
            _resize_maps(v, size, smooth=v.ndim == 4 and v.shape[1] == 3) if v.ndim == 4 else v
        )
    return scene.replace(
        images=_resize_maps(scene.images, size, smooth=True),
        K=K,
        depth=None if scene.depth is None else _resize_maps(scene.depth, size, smooth=False),
        extras=extras,
    )


def crop_scene(
    scene: Scene, top: int | Sequence[int], left: int | Sequence[int], height: int, width: int
) -> Scene:
    """Crop every view (offsets per view allowed); the principal point moves by the offset.

    Example:
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> s = synthetic_scene(0, views=2, height=32, width=40, natural_textures=0)
        >>> c = crop_scene(s, 4, 8, 16, 16)
        >>> float(s.K[0, 0, 2] - c.K[0, 0, 2])
        8.0
    """
    V = scene.num_views
    H, W = scene.size
    tops = [int(top)] * V if isinstance(top, int) else [int(t) for t in top]
    lefts = [int(left)] * V if isinstance(left, int) else [int(v) for v in left]
    if len(tops) != V or len(lefts) != V:
        raise ValueError(f"crop_scene: {len(tops)} tops / {len(lefts)} lefts for {V} views")
    for t, left_ in zip(tops, lefts):
        if not (0 <= t and t + height <= H and 0 <= left_ and left_ + width <= W):
            raise ValueError(
                f"crop_scene: window top={t} left={left_} {height}x{width} outside the {H}x{W} image"
            )

    def cut(x: torch.Tensor | None) -> torch.Tensor | None:
        if x is None:
            return None
        return torch.stack(
            [x[v, ..., t : t + height, c : c + width] for v, (t, c) in enumerate(zip(tops, lefts))]
        )

    K = scene.K.clone()
    K[:, 0, 2] -= torch.tensor(lefts, dtype=K.dtype, device=K.device)
    K[:, 1, 2] -= torch.tensor(tops, dtype=K.dtype, device=K.device)
    extras = {
        k: cut(v) if v.ndim >= 3 and tuple(v.shape[-2:]) == (H, W) else v
        for k, v in scene.extras.items()
    }
    return scene.replace(images=cut(scene.images), K=K, depth=cut(scene.depth), extras=extras)


@dataclasses.dataclass(frozen=True)
class Resize:
    """Transform: :func:`resize_scene` to ``size``."""

    size: tuple[int, int]

    def __call__(self, scene: Scene, *, generator: torch.Generator | None = None) -> Scene:
        return resize_scene(scene, self.size)


@dataclasses.dataclass(frozen=True)
class CenterCrop:
    """Transform: the central ``size`` window of every view."""

    size: tuple[int, int]

    def __call__(self, scene: Scene, *, generator: torch.Generator | None = None) -> Scene:
        H, W = scene.size
        h, w = self.size
        return crop_scene(scene, (H - h) // 2, (W - w) // 2, h, w)


@dataclasses.dataclass(frozen=True)
class RandomCrop:
    """Transform: a random ``size`` window, the same for all views unless ``per_view``."""

    size: tuple[int, int]
    per_view: bool = False

    def __call__(self, scene: Scene, *, generator: torch.Generator | None = None) -> Scene:
        H, W = scene.size
        h, w = self.size
        if h > H or w > W:
            raise ValueError(f"RandomCrop: {h}x{w} is larger than the {H}x{W} image")
        n = scene.num_views if self.per_view else 1
        tops = torch.randint(0, H - h + 1, (n,), generator=generator).tolist()
        lefts = torch.randint(0, W - w + 1, (n,), generator=generator).tolist()
        if n == 1:
            return crop_scene(scene, tops[0], lefts[0], h, w)
        return crop_scene(scene, tops, lefts, h, w)


@dataclasses.dataclass(frozen=True)
class Compose:
    """Apply transforms in order, sharing one generator."""

    transforms: tuple

    def __call__(self, scene: Scene, *, generator: torch.Generator | None = None) -> Scene:
        for t in self.transforms:
            scene = t(scene, generator=generator)
        return scene
