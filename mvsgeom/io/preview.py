"""Contact sheets of scenes: images above their depth (inverse depth, colour mapped)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..scene import Scene

__all__ = ["colorize_disparity", "preview_panel"]

# a compact perceptual colour ramp (dark blue -> cyan -> yellow -> dark red), linearly interpolated
_RAMP = np.array([[0.19, 0.07, 0.23], [0.16, 0.47, 0.94], [0.10, 0.85, 0.75], [0.55, 0.98, 0.24],
                  [0.98, 0.73, 0.20], [0.90, 0.29, 0.05], [0.48, 0.02, 0.01]])


def colorize_disparity(disparity: torch.Tensor, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """``(H, W)`` disparity -> uint8 ``(H, W, 3)``; invalid (<= 0) pixels black."""
    d = disparity.detach().cpu().double().numpy()
    valid = np.isfinite(d) & (d > 0)
    if not valid.any():
        return np.zeros((*d.shape, 3), np.uint8)
    lo = float(np.percentile(d[valid], 1)) if lo is None else lo
    hi = float(np.percentile(d[valid], 99)) if hi is None else hi
    x = np.clip((d - lo) / max(hi - lo, 1e-12), 0, 1) * (len(_RAMP) - 1)
    i = np.clip(np.floor(x).astype(int), 0, len(_RAMP) - 2)
    f = (x - i)[..., None]
    rgb = _RAMP[i] * (1 - f) + _RAMP[i + 1] * f
    rgb[~valid] = 0
    return (rgb * 255).round().astype(np.uint8)


def preview_panel(scenes: Sequence[Scene], *, path: str | Path | None = None, gap: int = 4) -> np.ndarray:
    """One row pair per scene: its views, then their colour-mapped inverse depth.

    Args:
        scenes: scenes of equal image size.
        path: if given, the panel is also saved there as PNG.
        gap: white pixels between tiles.

    Returns:
        uint8 ``(rows, cols, 3)``.

    Example:
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> preview_panel([synthetic_scene(0, views=2, height=24, width=32, natural_textures=0)]).shape
        (52, 68, 3)
    """
    H, W = scenes[0].size
    V = max(s.num_views for s in scenes)
    rows = []
    for s in scenes:
        img_row = [(s.images[v].detach().cpu().double().clamp(0, 1).permute(1, 2, 0).numpy() * 255).round()
                   .astype(np.uint8) for v in range(s.num_views)]
        disp = s.disparity
        dep_row = [colorize_disparity(disp[v, 0]) if disp is not None else np.zeros((H, W, 3), np.uint8)
                   for v in range(s.num_views)]
        for row in (img_row, dep_row):
            row += [np.full((H, W, 3), 255, np.uint8)] * (V - len(row))
            tiles = []
            for t in row:
                tiles += [t, np.full((H, gap, 3), 255, np.uint8)]
            rows += [np.concatenate(tiles[:-1], 1), np.full((gap, V * W + (V - 1) * gap, 3), 255, np.uint8)]
    panel = np.concatenate(rows[:-1], 0)
    if path is not None:
        from PIL import Image

        Image.fromarray(panel).save(Path(path))
    return panel
