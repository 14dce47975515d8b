"""Band-limited, view-independent surface textures for the synthetic renderer.

Every texture is a function of the surface point only (never of the view), and is low-pass
filtered by a Gaussian of standard deviation ``sigma`` (world units) chosen per material from its
worst pixel footprint over all views (``render.band_limits``). A texture therefore never has
detail finer than about a pixel in any view, so that bilinear warping of one rendered view into
another reproduces it (what the ground-truth consistency checks need).

* :class:`WaveTexture`: a sum of sinusoids of the 3-D (solid) or 2-D (surface) point, with the
  Gaussian applied exactly (each component scaled by ``exp(-2 pi^2 sigma^2 |w|^2)``). Spectra:
  ``"fractal"`` (band-limited noise, equal energy per octave), ``"mixed"`` (large colour
  blobs with fine grain), ``"stripes"`` (square-wave harmonics) and ``"checker"`` (products of
  two square waves), the last two with a little grain.
* :class:`ImageTexture`: a photograph (of a :class:`~mvsgeom.synthetic.photos.PhotoBank`: the
  sample images scikit-image ships, or the user's own folders), resampled so one texel is
  ``sigma``, blurred by one texel and sampled bilinearly with mirrored tiling, then tinted. It is
  the one way photographs reach surfaces; :class:`TextureBank` is the default renderer's bank.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from kornia.geometry.transform import remap

from .photos import PhotoBank, image_pyramid

__all__ = [
    "WaveTexture",
    "ImageTexture",
    "TextureBank",
    "random_wave_texture",
    "image_pyramid",
    "NATURAL_IMAGES",
]

# scikit-image's bundled sample images used as natural textures (colour and grey); never the
# Middlebury motorcycle pair, which is a real-data evaluation scene
NATURAL_IMAGES = (
    "astronaut.png",
    "brick.png",
    "camera.png",
    "chelsea.png",
    "coffee.png",
    "coins.png",
    "color.png",
    "grass.png",
    "gravel.png",
    "hubble_deep_field.jpg",
    "ihc.png",
    "moon.png",
    "rocket.jpg",
    "retina.jpg",
    "page.png",
)
WAVE_KINDS = ("fractal", "mixed", "stripes", "checker")
_WAVE_P = (0.35, 0.3, 0.15, 0.2)


@dataclasses.dataclass(frozen=True, eq=False)
class WaveTexture:
    """``colour(p) = base + sum_k amp_k * sin(2 pi <freq_k, p> + phase_k)``, Gaussian filtered.

    Frequencies are in cycles per unit of ``cutoff`` (:meth:`evaluate` multiplies them by
    ``1 / (2 pi sigma)``), so one random texture shows detail at every scene scale.

    Args:
        base: ``(3,)`` mean colour.
        freq: ``(K, D)`` frequencies (D = 2 surface, 3 solid), in units of the cutoff.
        phase: ``(K,)`` radians.
        amp: ``(K, 3)`` per-channel amplitudes.
    """

    base: torch.Tensor
    freq: torch.Tensor
    phase: torch.Tensor
    amp: torch.Tensor

    def evaluate(
        self,
        points: torch.Tensor,
        sigma: float,
        footprints: torch.Tensor | None = None,
        quantile: float = 0.9,
    ) -> torch.Tensor:
        """Colours ``(N, 3)`` at ``points (N, D)``.

        Args:
            points: texture-frame points (world units).
            sigma: the scale the frequencies are relative to (world units; the cutoff is
                ``1 / (2 pi sigma)``), and the isotropic Gaussian band limit when
                ``footprints`` is None.
            footprints: optional ``(M, D, D)`` footprint covariances (a sample of the pixels
                that see the surface, all views): each component of frequency ``w`` is then
                attenuated by ``exp(-2 pi^2 |w|^2 v)`` with ``v`` the ``quantile`` of
                ``w_hat^T C w_hat`` over the sample (an anisotropic, per-direction worst case).
            quantile: see ``footprints``.

        Example:
            >>> import numpy as np, torch
            >>> t = random_wave_texture(np.random.default_rng(0), dim=3)
            >>> t.evaluate(torch.zeros(5, 3), 0.01).shape
            torch.Size([5, 3])
        """
        dtype = points.dtype if points.is_floating_point() else torch.float32
        dev = points.device
        w = self.freq.to(dev, dtype) / (2.0 * math.pi * sigma)  # cycles per world unit
        w2 = (w * w).sum(-1)  # (K,)
        if footprints is None:
            var = torch.full_like(w2, sigma**2)
        else:
            wh = w / w2.sqrt().clamp(min=1e-30)[:, None]
            q = torch.einsum("ki,mij,kj->km", wh, footprints.to(dev, dtype), wh)  # (K, M)
            var = torch.quantile(q, quantile, dim=1)
        gain = torch.exp(-2.0 * math.pi**2 * w2 * var)
        arg = 2.0 * math.pi * (points.to(dtype) @ w.T) + self.phase.to(dev, dtype)
        amp = self.amp.to(dev, dtype) * gain[:, None]
        return self.base.to(dev, dtype) + torch.sin(arg) @ amp


def _square_harmonics(rng: np.random.Generator, f0: float, n: int) -> list[tuple[float, float]]:
    return [(k * f0, 4.0 / (math.pi * k)) for k in range(1, 2 * n, 2)]


def random_wave_texture(
    rng: np.random.Generator,
    *,
    dim: int = 3,
    kind: str | None = None,
    contrast: float | None = None,
) -> WaveTexture:
    """A random :class:`WaveTexture` (frequencies in cutoff units, up to 1.2).

    Args:
        rng: numpy generator (the only source of randomness).
        dim: 3 for a solid texture of the 3-D point, 2 for a surface texture of (u, v).
        kind: one of ``WAVE_KINDS`` (default random).
        contrast: per-channel RMS amplitude of the noise spectra (default random in
            [0.12, 0.25]); stripes and checkers use the difference of their two colours.
    """
    kind = kind or str(rng.choice(WAVE_KINDS, p=_WAVE_P))
    contrast = float(rng.uniform(0.12, 0.25)) if contrast is None else contrast
    c1 = rng.uniform(0.15, 0.85, 3)
    c2 = np.clip(c1 + rng.normal(0, 0.45, 3), 0.05, 0.95)
    base = 0.5 * (c1 + c2)
    diff = 0.5 * (c1 - c2)

    def unit() -> np.ndarray:
        v = rng.normal(size=dim)
        return v / np.linalg.norm(v)

    freqs, amps, phases = [], [], []
    tone = diff / (np.abs(diff).max() + 1e-9)

    def noise(k: int, lo: float, hi: float, rms: float, slope: float) -> None:
        mag = np.exp(rng.uniform(np.log(lo), np.log(hi), k))
        block = []
        for m in mag:
            freqs.append(unit() * m)
            block.append((rng.normal(0, 1, 3) * 0.6 + tone * rng.normal()) * m**slope)
            phases.append(rng.uniform(0, 2 * math.pi))
        block = np.array(block)
        block *= rms / np.sqrt((block**2).sum(0) / 2).clip(min=1e-9)
        amps.extend(block)

    if kind == "fractal":
        noise(64, 0.06, 1.2, contrast, 0.0)
    elif kind == "mixed":  # large colour blobs with fine grain on top
        noise(8, 0.01, 0.08, 1.5 * contrast, 0.0)
        noise(48, 0.15, 1.2, 0.7 * contrast, 0.0)
    elif kind == "stripes":
        d = unit()
        f0 = float(np.exp(rng.uniform(np.log(0.05), np.log(0.3))))
        ph = rng.uniform(0, 2 * math.pi)
        for f, a in _square_harmonics(rng, f0, 5):
            freqs.append(d * f)
            amps.append(diff * a)
            phases.append(ph * f / f0)
        noise(24, 0.2, 1.2, 0.3 * contrast, 0.0)
    elif kind == "checker":
        d1 = unit()
        d2 = unit()
        d2 = d2 - d1 * (d1 @ d2)
        d2 /= np.linalg.norm(d2) + 1e-12
        f0 = float(np.exp(rng.uniform(np.log(0.05), np.log(0.25))))
        p1, p2 = rng.uniform(0, 2 * math.pi, 2)
        # sin(a) sin(b) = (cos(a - b) - cos(a + b)) / 2 = (sin(a - b + pi/2) - sin(a + b + pi/2)) / 2
        for fa, aa in _square_harmonics(rng, f0, 3):
            for fb, ab in _square_harmonics(rng, f0, 3):
                for sgn in (-1.0, 1.0):
                    freqs.append(d1 * fa + sgn * d2 * fb)
                    amps.append(diff * (aa * ab * 0.5 * (-sgn)))
                    phases.append(p1 * fa / f0 + sgn * p2 * fb / f0 + math.pi / 2)
        noise(24, 0.2, 1.2, 0.3 * contrast, 0.0)
    else:
        raise ValueError(f"kind must be one of {WAVE_KINDS}, got {kind!r}")
    return WaveTexture(
        base=torch.tensor(base, dtype=torch.float64),
        freq=torch.tensor(np.array(freqs), dtype=torch.float64),
        phase=torch.tensor(np.array(phases), dtype=torch.float64),
        amp=torch.tensor(np.array(amps), dtype=torch.float64),
    )


@dataclasses.dataclass(frozen=True, eq=False)
class ImageTexture:
    """A photograph on a surface: ``uv`` (world units) -> colour, mirrored tiling.

    Args:
        image: ``(3, h, w)`` in [0, 1] at native resolution.
        size: world size of the image's width (height keeps the aspect ratio).
        offset: ``(2,)`` uv offset, world units.
        angle: in-plane rotation, radians.
        tint: ``(3,)`` colour multiplier.
        pyramid_levels: precomputed :func:`image_pyramid` of ``image`` (``PhotoBank`` caches it).
        saturation: colour saturation after the tint (0 grey, 1 unchanged).
        gamma: ``colour ** gamma`` last (1 unchanged); both are per-point colour maps, so the
            texture stays a function of the surface point only.
    """

    image: torch.Tensor
    size: float
    offset: tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    pyramid_levels: tuple[torch.Tensor, ...] | None = None
    saturation: float = 1.0
    gamma: float = 1.0

    def prepared(self, sigma_u: float, sigma_v: float | None = None) -> tuple[torch.Tensor, float]:
        """The image at a texel ``<= min(sigma_u, sigma_v)``, Gaussian blurred by ``sigma_u`` along
        its width and ``sigma_v`` along its height (world units, at least one texel); its texel.
        """
        sigma_v = sigma_u if sigma_v is None else sigma_v
        levels = self.pyramid
        texel0 = self.size / levels[0].shape[-1]
        s_min = min(sigma_u, sigma_v)
        k = int(math.floor(math.log2(s_min / texel0))) if s_min > texel0 else 0
        img = levels[min(max(k, 0), len(levels) - 1)]
        texel = self.size / img.shape[-1]
        return _blur(img, max(1.0, sigma_u / texel), max(1.0, sigma_v / texel)), texel

    @property
    def pyramid(self) -> tuple[torch.Tensor, ...]:
        """The image halved repeatedly (antialiased) down to 8 pixels; ``pyramid_levels`` if given."""
        if self.pyramid_levels is not None:
            return self.pyramid_levels
        return image_pyramid(self.image)

    def texture_frame(self, uv_covariances: torch.Tensor) -> torch.Tensor:
        """Footprint covariances ``(M, 2, 2)`` in uv rotated into the image's axes."""
        c, s = math.cos(self.angle), math.sin(self.angle)
        R = torch.tensor(
            [[c, -s], [s, c]], dtype=uv_covariances.dtype, device=uv_covariances.device
        )
        return R @ uv_covariances @ R.T

    def evaluate(
        self,
        uv: torch.Tensor,
        sigma: float,
        footprints: torch.Tensor | None = None,
        quantile: float = 0.9,
    ) -> torch.Tensor:
        """Colours ``(N, 3)`` at ``uv (N, 2)`` (world units).

        The band limit is ``sigma`` (isotropic), or with ``footprints (M, 2, 2)`` (uv
        covariances of a sample of the pixels seeing the surface) the ``quantile`` of the
        footprint variance along each image axis.
        """
        if footprints is None:
            su = sv = sigma
        else:
            ct = self.texture_frame(footprints)
            su = float(torch.quantile(ct[:, 0, 0], quantile).clamp(min=0).sqrt())
            sv = float(torch.quantile(ct[:, 1, 1], quantile).clamp(min=0).sqrt())
        return self._colour(self._sample(uv, max(su, 1e-12), max(sv, 1e-12)))

    def evaluate_per_point(self, uv: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """Colours ``(N, 3)`` at ``uv (N, 2)`` with an isotropic band limit ``sigma (N,)`` per point
        (world units): the image blurred at ``sigma_min * 2^k`` for the octaves covering the
        range, interpolated linearly in ``log2 sigma`` (trilinear mip-mapping). A function of the
        point whenever ``sigma`` is.

        Example:
            >>> t = ImageTexture(torch.rand(3, 64, 64), size=1.0)
            >>> uv = torch.rand(5, 2, dtype=torch.float64)
            >>> a = t.evaluate_per_point(uv, torch.full((5,), 0.05, dtype=torch.float64))
            >>> torch.allclose(a, t.evaluate(uv, 0.05))
            True
        """
        sigma = sigma.clamp(min=1e-12)
        lo = float(sigma.min())
        t = torch.log2(sigma / lo)
        n = int(math.ceil(float(t.max()))) if float(t.max()) > 0 else 0
        n = min(n, 10)
        t = t.clamp(max=n)
        samples = [self._sample(uv, lo * 2.0**k, lo * 2.0**k) for k in range(n + 1)]
        if n == 0:
            return self._colour(samples[0])
        S = torch.stack(samples)  # (n + 1, N, 3)
        k0 = t.floor().long().clamp(max=n - 1)
        a = (t - k0.to(t.dtype))[:, None]
        ar = torch.arange(uv.shape[0], device=uv.device)
        return self._colour((1 - a) * S[k0, ar] + a * S[k0 + 1, ar])

    def _sample(self, uv: torch.Tensor, su: float, sv: float) -> torch.Tensor:
        img, texel = self.prepared(su, sv)
        img = img.to(uv.device)
        h, w = img.shape[-2:]
        c, s = math.cos(self.angle), math.sin(self.angle)
        u = (c * uv[:, 0] - s * uv[:, 1] + self.offset[0]) / texel
        v = (s * uv[:, 0] + c * uv[:, 1] + self.offset[1]) / texel
        u, v = _mirror(u, w), _mirror(v, h)
        # texel lookup at pixel coordinates (Kornia's remap: integer texel centres, corners aligned)
        out = remap(
            img[None], u.to(img.dtype)[None, None], v.to(img.dtype)[None, None], align_corners=True
        )[0, :, 0].T
        return out.to(uv.dtype)

    def _colour(self, out: torch.Tensor) -> torch.Tensor:
        out = out * torch.tensor(self.tint, dtype=out.dtype, device=out.device)
        if self.saturation != 1.0:
            grey = out @ torch.tensor([0.299, 0.587, 0.114], dtype=out.dtype, device=out.device)
            out = grey[:, None] + self.saturation * (out - grey[:, None])
        if self.gamma != 1.0:
            out = out.clamp(0, 1) ** self.gamma
        return out


def _mirror(x: torch.Tensor, n: int) -> torch.Tensor:
    """Mirror-repeat texel coordinates into ``[0, n - 1]``."""
    period = 2.0 * (n - 1)
    x = torch.remainder(x, period)
    return torch.where(x > n - 1, period - x, x)


def _kernel(sigma: float, dtype: torch.dtype) -> tuple[torch.Tensor, int]:
    r = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-r, r + 1, dtype=dtype)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum(), r


def _blur(img: torch.Tensor, sigma_x: float, sigma_y: float | None = None) -> torch.Tensor:
    """Separable Gaussian blur (reflect padding) of ``(C, h, w)``, ``sigma_x`` along the width;
    an axis is replaced by its mean when its sigma exceeds a quarter of the image (nothing of it
    survives such a blur)."""
    sigma_y = sigma_x if sigma_y is None else sigma_y
    C, h, w = img.shape
    out = img[None]
    if 4 * sigma_x > w:
        out = out.mean(-1, keepdim=True).expand(1, C, h, w)
    else:
        k, r = _kernel(sigma_x, img.dtype)
        out = F.conv2d(
            F.pad(out, (r, r, 0, 0), mode="reflect"),
            k.view(1, 1, 1, -1).repeat(C, 1, 1, 1),
            groups=C,
        )
    if 4 * sigma_y > h:
        out = out.mean(-2, keepdim=True).expand(1, C, h, w)
    else:
        k, r = _kernel(sigma_y, img.dtype)
        out = F.conv2d(
            F.pad(out, (0, 0, r, r), mode="reflect"),
            k.view(1, 1, -1, 1).repeat(C, 1, 1, 1),
            groups=C,
        )
    return out[0].contiguous()


class TextureBank(PhotoBank):
    """The default renderer's photo bank: :class:`~mvsgeom.synthetic.photos.PhotoBank` over the
    fixed list ``NATURAL_IMAGES`` of scikit-image's data folder (kept so that the default
    ``synthetic_scene`` draws the same photos as before), which may be missing.

    Unlike ``PhotoBank`` it can be built without scikit-image (``available`` is then False and
    :meth:`image` raises ImportError naming the extra). Loading, caching and pyramids are
    ``PhotoBank``'s (``photos.load_photo``).

    Args:
        names: file names (default ``NATURAL_IMAGES``).
        folder: where they are (default: scikit-image's ``data`` folder).
        max_size: longest side after loading.

    Example:
        >>> bank = TextureBank()
        >>> bank.available
        True
        >>> bank.image(0).shape[0]
        3
    """

    def __init__(
        self,
        names: tuple[str, ...] = NATURAL_IMAGES,
        *,
        folder: str | Path | None = None,
        max_size: int = 512,
    ) -> None:
        self.names = tuple(names)
        self.max_size = max_size
        if folder is None:
            spec = importlib.util.find_spec("skimage")
            locs = list(spec.submodule_search_locations or []) if spec is not None else []
            folder = Path(locs[0]) / "data" if locs else None
        self.folder = None if folder is None else Path(folder)
        self.paths = tuple(self.folder / n for n in self.names) if self.folder is not None else ()
        self._cache: dict[int, torch.Tensor] = {}
        self._pyramids: dict[int, tuple[torch.Tensor, ...]] = {}

    @property
    def available(self) -> bool:
        """Whether the image folder exists (scikit-image installed)."""
        return self.folder is not None and self.folder.is_dir() and len(self.names) > 0

    def image(self, index: int) -> torch.Tensor:
        """Image ``index`` as float32 ``(3, h, w)`` in [0, 1]."""
        if not self.available:
            raise ImportError(
                "natural textures need scikit-image's sample images: "
                "pip install mvsgeom-atvsnet[data] (or pass natural_textures=0)"
            )
        return super().image(index)
