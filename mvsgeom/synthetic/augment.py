"""The release's photometric augmentation, and per-image standardisation.

Per view, independently (the release augments each image on its own): ``x ** gamma`` with
``gamma ~ U(0.8, 1.2)``, then ``x * brightness`` with ``brightness ~ U(0.5, 1.5)``, then an
optional colour shift (each channel multiplied by ``U(1 - color, 1 + color)``; the release's
"colour noise 0.1"), clipped to [0, 1]; finally optional per-image standardisation
``(x - mean) / max(std, 1 / sqrt(N))`` over all channels and pixels of each image (as
``tf.image.per_image_standardization``), which leaves [0, 1].

Geometry (K, poses, depth) is untouched.
"""

from __future__ import annotations

import dataclasses

import torch

from ..core.scene import Scene

__all__ = ["PhotometricAugment", "photometric_augment", "standardize_images"]


def standardize_images(images: torch.Tensor) -> torch.Tensor:
    """Per-image standardisation of ``(..., C, H, W)``: zero mean, unit std per image.

    Example:
        >>> x = standardize_images(torch.rand(2, 3, 8, 8))
        >>> bool(x.mean((-3, -2, -1)).abs().max() < 1e-6)
        True
    """
    n = images.shape[-3] * images.shape[-2] * images.shape[-1]
    mean = images.mean((-3, -2, -1), keepdim=True)
    std = images.std((-3, -2, -1), keepdim=True, unbiased=False)
    return (images - mean) / std.clamp(min=n**-0.5)


def photometric_augment(
    images: torch.Tensor,
    *,
    generator: torch.Generator | None = None,
    gamma: tuple[float, float] | None = (0.8, 1.2),
    brightness: tuple[float, float] | None = (0.5, 1.5),
    color: float | None = 0.1,
    per_view: bool = True,
    standardize: bool = False,
) -> torch.Tensor:
    """Augment ``images (V, 3, H, W)`` in [0, 1] (see the module docstring).

    Args:
        images: views of one sample.
        generator: the source of randomness (default: torch's global generator).
        gamma, brightness: uniform ranges, or None to skip.
        color: per-channel gain spread, or None / 0 to skip.
        per_view: draw the parameters per view (the release) or once for all views.
        standardize: apply :func:`standardize_images` at the end.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> out = photometric_augment(torch.rand(2, 3, 4, 4), generator=g)
        >>> tuple(out.shape), bool(out.min() >= 0 and out.max() <= 1)
        ((2, 3, 4, 4), True)
    """
    V = images.shape[0]
    n = V if per_view else 1

    def draw(lo: float, hi: float, *shape: int) -> torch.Tensor:
        u = torch.rand(n, *shape, generator=generator, dtype=torch.float64)
        u = (lo + (hi - lo) * u).to(images.device, images.dtype)
        return u.expand(V, *shape) if n == 1 else u

    x = images.clamp(0, 1)
    if gamma is not None:
        x = x ** draw(*gamma, 1, 1, 1)
    if brightness is not None:
        x = x * draw(*brightness, 1, 1, 1)
    if color:
        x = x * draw(1 - color, 1 + color, images.shape[1], 1, 1)
    x = x.clamp(0, 1)
    return standardize_images(x) if standardize else x


@dataclasses.dataclass(frozen=True)
class PhotometricAugment:
    """Scene transform applying :func:`photometric_augment` to the images (a dataset ``transform``).

    Example:
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> aug = PhotometricAugment()
        >>> s = aug(synthetic_scene(0, views=2, height=16, width=16, natural_textures=0),
        ...         generator=torch.Generator().manual_seed(1))
        >>> s.images.shape
        torch.Size([2, 3, 16, 16])
    """

    gamma: tuple[float, float] | None = (0.8, 1.2)
    brightness: tuple[float, float] | None = (0.5, 1.5)
    color: float | None = 0.1
    per_view: bool = True
    standardize: bool = False

    def __call__(self, scene: Scene, *, generator: torch.Generator | None = None) -> Scene:
        return scene.replace(
            images=photometric_augment(
                scene.images,
                generator=generator,
                gamma=self.gamma,
                brightness=self.brightness,
                color=self.color,
                per_view=self.per_view,
                standardize=self.standardize,
            )
        )
