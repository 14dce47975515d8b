"""Photographs as textures: a bank of photo files and random crops of them (scale, rotation,
flip, colour), for synthetic training scenes that look like photographs.

Sources: the photographs scikit-image ships inside its wheel (:data:`SKIMAGE_PHOTOS`, read with
Pillow from its data folder, which is located, not imported; nothing is downloaded) and any
folders of the user's own photos (``*.png``, ``*.jpg``, ``*.jpeg``, ``*.bmp``, ``*.tif``,
``*.tiff``, ``*.webp``; searched recursively). :data:`EXCLUDED` names files that are never
used: the Middlebury *Motorcycle* pair, an evaluation scene.

:func:`photo_patch` is the deterministic core: an ``(h, w)`` patch centred at ``center`` of an
image, magnified by ``scale`` and rotated by ``angle`` (bilinear, mirrored at the borders), then
colour-mapped. :func:`random_photo_patch` draws those parameters from a ``torch.Generator``.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from kornia.geometry.transform import warp_affine

__all__ = [
    "SKIMAGE_PHOTOS",
    "EXCLUDED",
    "PHOTO_SUFFIXES",
    "PhotoBank",
    "photo_patch",
    "random_photo_patch",
    "image_pyramid",
    "load_photo",
]

#: scikit-image's bundled photographs of real things (no charts, masks or renderings).
SKIMAGE_PHOTOS = (
    "astronaut.png",
    "brick.png",
    "camera.png",
    "cell.png",
    "chelsea.png",
    "clock_motion.png",
    "coffee.png",
    "coins.png",
    "grass.png",
    "gravel.png",
    "hubble_deep_field.jpg",
    "ihc.png",
    "moon.png",
    "page.png",
    "retina.jpg",
    "rocket.jpg",
)
#: Never used as textures: evaluation images.
EXCLUDED = ("motorcycle_left.png", "motorcycle_right.png")
PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def _skimage_data_folder() -> Path | None:
    spec = importlib.util.find_spec("skimage")
    locs = list(spec.submodule_search_locations or []) if spec is not None else []
    return Path(locs[0]) / "data" if locs else None


class PhotoBank:
    """Photo files, loaded on first use as ``(3, H, W)`` float32 tensors in ``[0, 1]`` (grey
    images repeated to 3 channels), at most ``max_size`` pixels per side.

    Args:
        folders: folders of the user's photos (searched recursively, files sorted by path).
        skimage: also use :data:`SKIMAGE_PHOTOS` (those present in scikit-image's data folder).
        max_size: longest side after loading (larger images are reduced, keeping the aspect).

    Raises:
        ValueError: a folder does not exist, ``max_size < 8``, or the bank has no photo at all.

    Example:
        >>> bank = PhotoBank()
        >>> img = bank.image(0)
        >>> img.shape[0], bool(0 <= img.min() and img.max() <= 1), len(bank) >= 10
        (3, True, True)
    """

    def __init__(
        self, folders: Iterable[str | Path] = (), *, skimage: bool = True, max_size: int = 512
    ) -> None:
        if not isinstance(max_size, int) or max_size < 8:
            raise ValueError(f"max_size: expected an int >= 8, got {max_size!r}")
        self.max_size = max_size
        paths: list[Path] = []
        if skimage:
            data = _skimage_data_folder()
            if data is not None:
                paths += [data / n for n in SKIMAGE_PHOTOS if (data / n).is_file()]
        for folder in folders:
            folder = Path(folder)
            if not folder.is_dir():
                raise ValueError(f"folders: {str(folder)!r} is not a folder")
            found = sorted(
                p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES
            )
            paths += [p for p in found if p.name not in EXCLUDED]
        if not paths:
            raise ValueError(
                "PhotoBank: no photos (scikit-image's data folder is missing and no folder has "
                f"files ending in {', '.join(PHOTO_SUFFIXES)})"
            )
        self.paths: tuple[Path, ...] = tuple(paths)
        self._cache: dict[int, torch.Tensor] = {}
        self._pyramids: dict[int, tuple[torch.Tensor, ...]] = {}

    @property
    def available(self) -> bool:
        """Whether the bank has photos to read (always true for a constructed ``PhotoBank``)."""
        return len(self.paths) > 0

    def __len__(self) -> int:
        return len(self.paths)

    def pyramid(self, index: int) -> tuple[torch.Tensor, ...]:
        """:func:`image_pyramid` of photo ``index`` (cached; what ``ImageTexture`` samples)."""
        if index not in self._pyramids:
            self._pyramids[index] = image_pyramid(self.image(index))
        return self._pyramids[index]

    def image(self, index: int) -> torch.Tensor:
        """``(3, H, W)`` float32 in ``[0, 1]`` of photo ``index``.

        Raises:
            IndexError: ``index`` out of range.
            ValueError: the file is not a readable image (the message names it).
        """
        if not 0 <= index < len(self.paths):
            raise IndexError(f"index: expected 0 <= index < {len(self.paths)}, got {index}")
        if index not in self._cache:
            self._cache[index] = load_photo(self.paths[index], self.max_size)
        return self._cache[index]


def load_photo(path: str | Path, max_size: int = 512) -> torch.Tensor:
    """Read one photo file as float32 ``(3, H, W)`` in ``[0, 1]`` (Pillow; grey repeated to 3
    channels), reduced with Lanczos so its longest side is at most ``max_size``.

    The one image loader of the renderer: :class:`PhotoBank` and ``textures.TextureBank`` use it.

    Raises:
        ValueError: the file is not a readable image (the message names it).

    Example:
        >>> import tempfile, numpy as np
        >>> from PIL import Image
        >>> p = Path(tempfile.mkdtemp()) / "a.png"
        >>> Image.fromarray(np.full((20, 40, 3), 255, np.uint8)).save(p)
        >>> img = load_photo(p, 10)
        >>> tuple(img.shape), float(img.max())
        ((3, 5, 10), 1.0)
    """
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            im = im.convert("RGB")
            im.thumbnail((max_size, max_size), Image.Resampling.LANCZOS)
            data = torch.frombuffer(bytearray(im.tobytes()), dtype=torch.uint8)
            img = data.reshape(im.height, im.width, 3).permute(2, 0, 1)
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise ValueError(f"photo {str(path)!r}: not a readable image ({exc})") from None
    return img.float() / 255.0


def image_pyramid(image: torch.Tensor, *, min_size: int = 8) -> tuple[torch.Tensor, ...]:
    """``image (3, h, w)`` and its successive antialiased halvings, down to ``min_size`` pixels.

    Example:
        >>> [tuple(t.shape[-2:]) for t in image_pyramid(torch.rand(3, 32, 48))]
        [(32, 48), (16, 24), (8, 12)]
    """
    levels = [image]
    while min(levels[-1].shape[-2:]) >= 2 * min_size:
        h, w = levels[-1].shape[-2:]
        levels.append(
            F.interpolate(
                levels[-1][None],
                size=(h // 2, w // 2),
                mode="bilinear",
                align_corners=False,
                antialias=True,
            )[0]
        )
    return tuple(levels)


def photo_patch(
    image: torch.Tensor,
    size: tuple[int, int],
    *,
    center: Sequence[float],
    scale: float = 1.0,
    angle: float = 0.0,
    flip: bool = False,
    gains: Sequence[float] = (1.0, 1.0, 1.0),
    saturation: float = 1.0,
    gamma: float = 1.0,
) -> torch.Tensor:
    """An ``(h, w)`` patch of ``image``: output pixel ``(x, y)`` shows the image at
    ``center + R(angle) ((x, y) - c) / scale`` (``c = ((w - 1) / 2, (h - 1) / 2)``, pixel centres
    at integers, bilinear, reflected at the borders), mirrored left-right first if ``flip``;
    then ``clamp(gains * grey_mix(saturation)) ** gamma``.

    Args:
        image: ``(C, H, W)`` with ``C`` 1 or 3, values in ``[0, 1]``.
        size: ``(h, w)`` of the patch.
        center: ``(x, y)`` in image pixels where the patch centre lands.
        scale: magnification (> 0; 2 shows half as much of the image, twice as large).
        angle: rotation, degrees.
        flip: mirror the patch left-right.
        gains: per-channel gains (white balance and exposure).
        saturation: 0 grey, 1 unchanged, > 1 more colourful.
        gamma: > 0.

    Returns:
        ``(C, h, w)`` in ``[0, 1]``, dtype of ``image``.

    Example:
        >>> img = torch.rand(3, 20, 30)
        >>> p = photo_patch(img, (4, 6), center=(12.5, 8.5))  # rows 7..10, columns 10..15
        >>> torch.allclose(p, img[:, 7:11, 10:16], atol=1e-5)
        True
    """
    if image.ndim != 3 or image.shape[0] not in (1, 3):
        raise ValueError(f"image: expected (C, H, W) with C 1 or 3, got shape {tuple(image.shape)}")
    h, w = (int(v) for v in size)
    if h < 1 or w < 1:
        raise ValueError(f"size: expected positive (h, w), got {size!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: expected a finite value > 0, got {scale!r}")
    if not (math.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma: expected a finite value > 0, got {gamma!r}")
    if len(gains) != image.shape[0] and len(gains) != 3:
        raise ValueError(f"gains: expected {image.shape[0]} values, got {len(gains)}")
    dtype, dev = image.dtype, image.device
    a = math.radians(angle)
    cos, sin = math.cos(a) / scale, math.sin(a) / scale
    cx, cy = (w - 1) / 2, (h - 1) / 2
    fx = -1.0 if flip else 1.0
    # source = M_src_out @ (x, y, 1): rotate/scale about the patch centre, then move to `center`
    m = torch.tensor([[fx * cos, -sin, 0.0], [fx * sin, cos, 0.0]], dtype=torch.float64)
    m[:, 2] = torch.tensor([float(center[0]), float(center[1])], dtype=torch.float64) - m[
        :, :2
    ] @ torch.tensor([cx, cy], dtype=torch.float64)
    out_T_src = torch.linalg.inv(
        torch.cat([m, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)])
    )[:2]
    patch = warp_affine(
        image[None],
        out_T_src[None].to(dtype=dtype, device=dev),
        (h, w),
        mode="bilinear",
        padding_mode="reflection",
        align_corners=True,
    )[0]
    C = image.shape[0]
    if C == 3 and saturation != 1.0:
        grey = (0.299 * patch[0] + 0.587 * patch[1] + 0.114 * patch[2])[None]
        patch = grey + saturation * (patch - grey)
    g = torch.tensor([float(v) for v in gains][:C], dtype=dtype, device=dev).view(-1, 1, 1)
    patch = (patch * g).clamp(0, 1)
    return patch if gamma == 1.0 else patch.pow(gamma)


def random_photo_patch(
    bank: PhotoBank,
    size: tuple[int, int],
    generator: torch.Generator,
    *,
    scale: tuple[float, float] = (0.5, 2.0),
    rotation: float = 180.0,
    flip: float = 0.5,
    gain: float = 0.2,
    white_balance: float = 0.1,
    saturation: tuple[float, float] = (0.6, 1.4),
    gamma: float = 0.15,
) -> tuple[torch.Tensor, dict]:
    """A random patch of a random photo of ``bank`` and the parameters drawn.

    Draws (all from ``generator``): the photo; ``scale`` log-uniform in the range; the angle
    uniform in ``[-rotation, rotation]`` degrees; a flip with probability ``flip``; the centre
    uniform over the image; an exposure ``exp(N(0, gain))`` times per-channel white balance
    ``exp(N(0, white_balance))``; the saturation uniform in its range; ``gamma = exp(N(0, gamma))``.

    Returns:
        ``((3, h, w) float32 in [0, 1], {"index", "center", "scale", "angle", "flip", "gains",
        "saturation", "gamma"})``.

    Example:
        >>> bank = PhotoBank()
        >>> a, pa = random_photo_patch(bank, (32, 48), torch.Generator().manual_seed(3))
        >>> b, pb = random_photo_patch(bank, (32, 48), torch.Generator().manual_seed(3))
        >>> a.shape, torch.equal(a, b), pa == pb
        (torch.Size([3, 32, 48]), True, True)
    """
    lo, hi = scale
    if not (0 < lo <= hi):
        raise ValueError(f"scale: expected 0 < lo <= hi, got {scale!r}")

    def u() -> float:
        return float(torch.rand((), generator=generator, dtype=torch.float64))

    def n() -> float:
        return float(torch.randn((), generator=generator, dtype=torch.float64))

    index = int(torch.randint(len(bank), (), generator=generator))
    img = bank.image(index)
    H, W = img.shape[-2:]
    params = {
        "index": index,
        "scale": math.exp(math.log(lo) + u() * (math.log(hi) - math.log(lo))),
        "angle": (2 * u() - 1) * rotation,
        "flip": u() < flip,
        "center": (u() * (W - 1), u() * (H - 1)),
    }
    exposure = math.exp(gain * n())
    params["gains"] = tuple(exposure * math.exp(white_balance * n()) for _ in range(3))
    params["saturation"] = saturation[0] + u() * (saturation[1] - saturation[0])
    params["gamma"] = math.exp(gamma * n())
    patch = photo_patch(
        img,
        size,
        center=params["center"],
        scale=params["scale"],
        angle=params["angle"],
        flip=params["flip"],
        gains=params["gains"],
        saturation=params["saturation"],
        gamma=params["gamma"],
    )
    return patch, params
