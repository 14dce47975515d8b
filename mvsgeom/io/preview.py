"""Pictures of scenes and depth maps: Kornia colour maps, error maps, tile panels."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..core.disparity import usable
from ..core.scene import Scene

__all__ = ["colorize", "error_map", "to_uint8", "tile_grid", "depth_panel", "preview_panel"]


def colorize(
    disparity: torch.Tensor,
    lo: float | None = None,
    hi: float | None = None,
    colormap: str = "turbo",
) -> torch.Tensor:
    """``(H, W)`` (or ``(1, H, W)``) inverse depth -> ``(3, H, W)`` RGB in [0, 1] with a Kornia
    colour map; values are scaled from ``lo`` to ``hi`` (default the 1st / 99th percentile of
    the valid ones); invalid (<= 0) pixels are black.

    Example:
        >>> rgb = colorize(torch.tensor([[0.5, 1.0], [0.0, 2.0]]))
        >>> rgb.shape, rgb[:, 1, 0].tolist()
        (torch.Size([3, 2, 2]), [0.0, 0.0, 0.0])
    """
    from kornia.color import ColorMap, apply_colormap

    d = disparity.detach().float().cpu().reshape(disparity.shape[-2:])
    valid = usable(d)
    if not bool(valid.any()):
        return torch.zeros(3, *d.shape)
    v = d[valid]
    lo = float(torch.quantile(v, 0.01)) if lo is None else lo
    hi = float(torch.quantile(v, 0.99)) if hi is None else hi
    x = ((d - lo) / max(hi - lo, 1e-12)).clamp(0, 1)
    rgb = apply_colormap(x[None, None], ColorMap(colormap, num_colors=256))[0]  # (3, H, W)
    return torch.where(valid[None], rgb, 0.0)


def error_map(pred: torch.Tensor, gt: torch.Tensor, max_rel: float = 0.3) -> torch.Tensor:
    """``(H, W)`` depths -> ``(3, H, W)``: ``|pred - gt| / gt`` from 0 to ``max_rel`` in Kornia's
    ``hot`` colour map, grey where either depth is unknown.

    Example:
        >>> e = error_map(torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 1.0]]))
        >>> e[:, 0, 0].tolist(), e[:, 0, 1].tolist()
        ([0.0, 0.0, 0.0], [0.5, 0.5, 0.5])
    """
    from kornia.color import ColorMap, apply_colormap

    ok = (gt > 0) & (pred > 0)
    rel = torch.where(ok, (pred - gt).abs() / torch.where(ok, gt, 1.0), 0.0)
    x = (rel / max_rel).clamp(0, 1)
    rgb = apply_colormap(x[None, None], ColorMap("hot", num_colors=256))[0]
    return torch.where(ok[None], rgb, 0.5)


def to_uint8(rgb: torch.Tensor, zoom: int = 1) -> np.ndarray:
    """``(3, H, W)`` in [0, 1] -> uint8 ``(zoom H, zoom W, 3)`` (nearest-neighbour magnified)."""
    a = (rgb.detach().cpu().clamp(0, 1) * 255).round().to(torch.uint8).permute(1, 2, 0).numpy()
    return a.repeat(zoom, 0).repeat(zoom, 1)


def tile_grid(rows: Sequence[Sequence[np.ndarray]], *, gap: int = 4) -> np.ndarray:
    """uint8 tiles of one size, row by row, ``gap`` white pixels between them (short rows are
    padded with white).

    Example:
        >>> t = np.zeros((2, 3, 3), np.uint8)
        >>> tile_grid([[t, t], [t]], gap=1).shape
        (5, 7, 3)
    """
    h, w = rows[0][0].shape[:2]
    cols = max(len(r) for r in rows)
    grid = np.full((len(rows) * (h + gap) - gap, cols * (w + gap) - gap, 3), 255, np.uint8)
    for i, row in enumerate(rows):
        for j, t in enumerate(row):
            grid[i * (h + gap) : i * (h + gap) + h, j * (w + gap) : j * (w + gap) + w] = t
    return grid


def depth_panel(
    rows: list[dict[str, torch.Tensor]], path: str | Path, *, zoom: int = 3
) -> np.ndarray:
    """Write a ``len(rows) x 4`` picture panel (reference, GT, prediction, error) to ``path``.

    GT and prediction share one colour scale (the 1st / 99th percentile of the GT inverse depth).

    Args:
        rows: per scene ``image (3, H, W)`` in [0, 1], ``gt (H, W)`` and ``pred (H, W)`` depths.
        path: the PNG file.
        zoom: nearest-neighbour magnification of every tile.

    Returns:
        The panel, uint8 ``(H', W', 3)``.
    """
    from PIL import Image, ImageDraw

    from ..core.disparity import depth_to_disparity

    titles = ["reference", "GT inverse depth", "prediction", "|pred - gt| / gt (0..30%)"]
    tiles = []
    for r in rows:
        gt_disp, pred_disp = (depth_to_disparity(r[k])[0] for k in ("gt", "pred"))
        v = gt_disp[gt_disp > 0]
        lo, hi = float(torch.quantile(v, 0.01)), float(torch.quantile(v, 0.99))
        tiles.append(
            [
                to_uint8(t, zoom)
                for t in (
                    r["image"],
                    colorize(gt_disp, lo, hi),
                    colorize(pred_disp, lo, hi),
                    error_map(r["pred"], r["gt"]),
                )
            ]
        )
    gap, head, foot, bar = 4, 18, 40, 10
    grid = tile_grid(tiles, gap=gap)
    panel = np.full((head + grid.shape[0] + gap + foot, grid.shape[1], 3), 255, np.uint8)
    panel[head : head + grid.shape[0]] = grid
    # colour bars under the depth columns (one scale per row: far .. near) and the error column
    w = tiles[0][0].shape[1]
    yb = head + grid.shape[0] + gap + 2
    ramp = torch.linspace(0, 1, 2 * w + gap)[None].expand(bar, -1)
    panel[yb : yb + bar, w + gap : 3 * w + 2 * gap] = to_uint8(colorize(ramp + 1, 1.0, 2.0), 1)
    err_ramp = torch.linspace(0, 1, w)[None].expand(bar, -1)
    panel[yb : yb + bar, 3 * (w + gap) :] = to_uint8(
        error_map(1 + 0.3 * err_ramp, torch.ones(bar, w)), 1
    )
    img = Image.fromarray(panel)
    draw = ImageDraw.Draw(img)
    for j, t in enumerate(titles):
        draw.text((j * (w + gap) + 2, 3), t, fill=(0, 0, 0))
    legend = [
        (w + gap, "far (per-row 1st pct)"),
        (3 * w + gap - 110, "near (99th pct)"),
        (3 * (w + gap), "0%"),
        (4 * w + 3 * gap - 42, ">=30%"),
    ]
    for x, t in legend:
        draw.text((x + 2, yb + bar + 2), t, fill=(0, 0, 0))
    draw.text((2, yb + 2), "error: grey = no estimate", fill=(0, 0, 0))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return np.asarray(img)


def preview_panel(
    scenes: Sequence[Scene], *, path: str | Path | None = None, gap: int = 4
) -> np.ndarray:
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
    rows = []
    for s in scenes:
        disp = s.disparity
        rows.append([to_uint8(im.double()) for im in s.images])
        rows.append(
            [
                to_uint8(colorize(d[0])) if disp is not None else np.zeros((H, W, 3), np.uint8)
                for d in (disp if disp is not None else s.images)
            ]
        )
    panel = tile_grid(rows, gap=gap)
    if path is not None:
        from PIL import Image

        Image.fromarray(panel).save(Path(path))
    return panel
