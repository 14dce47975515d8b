"""A camera's photometric pipeline for rendered views: exposure, white balance, lens blur, sensor
noise, gamma and JPEG compression, drawn per view.

Only images pass through it: depth, cameras and every other ground truth are untouched, and the
clean render (what the geometry predicts) stays available to the caller. Order, per view ``v``:
``x = clamp(x * exposure_v * wb_v)`` (wb per channel), Gaussian blur of ``sigma_v`` pixels
(Kornia's ``gaussian_blur2d``, reflect borders), signal-dependent noise of variance
``s_v^2 (1 + 3 x)`` (read noise ``s_v``, shot noise growing with the signal), ``x ** gamma_v``, and
with probability ``jpeg_probability`` a Pillow JPEG round trip at quality ``q_v``.
"""

from __future__ import annotations

import dataclasses
import io
import math

import numpy as np
import torch

__all__ = ["SensorEffects", "apply_sensor"]


@dataclasses.dataclass(frozen=True)
class SensorEffects:
    """Per-view photometric effects; every field at its off value (0 / None) disables that effect.

    Args:
        exposure: standard deviation of the log exposure gain.
        white_balance: standard deviation of the per-channel log gain.
        gamma: standard deviation of the log gamma.
        blur: largest Gaussian blur sigma in pixels (``sigma_v ~ U(0, blur)``).
        noise: ``(lo, hi)`` range of the read-noise standard deviation (``s_v ~ U(lo, hi)``), or None.
        jpeg: ``(lo, hi)`` JPEG quality range (integers in 1..95), or None.
        jpeg_probability: share of views that are JPEG compressed.

    Example:
        >>> SensorEffects().enabled, SensorEffects(blur=1.0).enabled
        (False, True)
    """

    exposure: float = 0.0
    white_balance: float = 0.0
    gamma: float = 0.0
    blur: float = 0.0
    noise: tuple[float, float] | None = None
    jpeg: tuple[int, int] | None = None
    jpeg_probability: float = 1.0

    def __post_init__(self) -> None:
        for name in ("exposure", "white_balance", "gamma", "blur"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite value >= 0, got {v!r}")
        if self.noise is not None and not (0 <= self.noise[0] <= self.noise[1]):
            raise ValueError(f"noise: expected (lo, hi) with 0 <= lo <= hi, got {self.noise!r}")
        if self.jpeg is not None and not (1 <= self.jpeg[0] <= self.jpeg[1] <= 95):
            raise ValueError(
                f"jpeg: expected (lo, hi) qualities with 1 <= lo <= hi <= 95, got {self.jpeg!r}"
            )
        if not 0 <= self.jpeg_probability <= 1:
            raise ValueError(
                f"jpeg_probability: expected a value in [0, 1], got {self.jpeg_probability!r}"
            )

    @property
    def enabled(self) -> bool:
        """Whether any effect is on."""
        return bool(
            self.exposure
            or self.white_balance
            or self.gamma
            or self.blur
            or self.noise is not None
            or (self.jpeg is not None and self.jpeg_probability > 0)
        )


def _jpeg(image: torch.Tensor, quality: int) -> torch.Tensor:
    """Pillow JPEG round trip of ``(3, H, W)`` in [0, 1] (quantised to 8 bits)."""
    from PIL import Image

    a = (image.clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).cpu().numpy()
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="JPEG", quality=int(quality))
    buf.seek(0)
    with Image.open(buf) as im:
        b = np.asarray(im.convert("RGB"), dtype=np.float64) / 255.0
    return torch.from_numpy(b.transpose(2, 0, 1).copy()).to(image.device, image.dtype)


def apply_sensor(
    images: torch.Tensor, effects: SensorEffects, rng: np.random.Generator
) -> torch.Tensor:
    """``images (V, 3, H, W)`` in [0, 1] through the camera pipeline (module docstring).

    Args:
        images: the clean views.
        effects: what to apply.
        rng: numpy generator, the only source of randomness (a fixed number of draws per view,
            whatever the options, so one effect's draws do not shift another's).

    Returns:
        ``(V, 3, H, W)`` in [0, 1], dtype of ``images``.

    Example:
        >>> x = torch.rand(2, 3, 16, 16, dtype=torch.float64)
        >>> torch.equal(apply_sensor(x, SensorEffects(), np.random.default_rng(0)), x)
        True
        >>> y = apply_sensor(x, SensorEffects(blur=2.0, noise=(0.01, 0.02), jpeg=(50, 90)), np.random.default_rng(0))
        >>> y.shape == x.shape and bool((y - x).abs().max() > 0.01)
        True
    """
    if not effects.enabled:
        return images
    from kornia.filters import gaussian_blur2d

    V = images.shape[0]
    out = []
    for v in range(V):
        z = rng.standard_normal(5)  # exposure, wb (3), gamma
        u = rng.uniform(size=4)  # blur, noise, jpeg coin, jpeg quality
        noise_rng = np.random.default_rng(int(rng.integers(2**62)))
        x = images[v : v + 1]
        gain = math.exp(effects.exposure * z[0]) * np.exp(effects.white_balance * z[1:4])
        if effects.exposure or effects.white_balance:
            x = (x * torch.tensor(gain, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)).clamp(
                0, 1
            )
        sigma = effects.blur * u[0]
        if sigma > 0.05:
            k = 2 * int(math.ceil(3 * sigma)) + 1
            x = gaussian_blur2d(x, (k, k), (sigma, sigma), border_type="reflect")
        if effects.noise is not None:
            s = effects.noise[0] + (effects.noise[1] - effects.noise[0]) * u[1]
            n = torch.from_numpy(noise_rng.standard_normal(size=tuple(x.shape))).to(
                x.device, x.dtype
            )
            x = (x + s * torch.sqrt(1 + 3 * x.clamp(0, 1)) * n).clamp(0, 1)
        if effects.gamma:
            x = x.clamp(0, 1) ** math.exp(effects.gamma * z[4])
        if effects.jpeg is not None and u[2] < effects.jpeg_probability:
            q = int(round(effects.jpeg[0] + (effects.jpeg[1] - effects.jpeg[0]) * u[3]))
            x = _jpeg(x[0], q)[None]
        out.append(x.clamp(0, 1))
    return torch.cat(out)
