"""A sample to start from (``atvsnet sample --out DIR``): :func:`write_sample` renders one synthetic scene and writes

* ``DIR/scene/``: the scene in MVSNet layout (PNG images, cam files with the exact depth range,
  ``pair.txt``, exact depth maps), for ``atvsnet predict`` / ``fuse`` / ``evaluate``;
* ``DIR/photos/``: the same views as plain JPEG photos (no cameras), for ``atvsnet reconstruct``;
* ``DIR/gt_points.ply``: the renderer's exact surface points (every pixel of every view at its
  exact depth), to score a reconstruction with ``mvsgeom.pointcloud_metrics``.

The scene is ``synthetic_scene`` with photo textures on every surface (``natural_textures=1``)
and baselines of 10-30 % of the distance to the look-at target, so structure from motion has
features and parallax.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..fusion import fuse_depth_maps
from ..io import write_mvsnet, write_ply
from .scenes import synthetic_scene

__all__ = ["write_sample", "SAMPLE_OPTIONS"]

#: synthetic_scene options of the sample (photo-textured, SfM-friendly baselines).
SAMPLE_OPTIONS = dict(natural_textures=1.0, baseline=(0.1, 0.3))


def write_sample(out: str | Path, *, seed: int = 3, views: int = 12, height: int = 240, width: int = 320,
                 jpeg_quality: int = 95) -> dict[str, Any]:
    """Render a sample scene and write ``scene/``, ``photos/`` and ``gt_points.ply`` under ``out``.

    Returns:
        ``{"scene", "photos", "gt_points", "views", "size", "seed"}`` (paths as strings).

    Example:
        >>> import tempfile
        >>> info = write_sample(tempfile.mkdtemp(), views=2, height=24, width=32)
        >>> len(list(Path(info["photos"]).glob("*.jpg"))), info["size"]
        (2, [24, 32])
    """
    from PIL import Image

    if views < 2:
        raise ValueError(f"--views must be >= 2, got {views}")
    if height < 8 or width < 8:
        raise ValueError(f"--size must be at least 8x8, got {height}x{width}")
    out = Path(out)
    scene = synthetic_scene(seed, views=views, height=height, width=width, dtype=torch.float64, **SAMPLE_OPTIONS)
    write_mvsnet(out / "scene", scene.replace(extras={}))
    photos = out / "photos"
    photos.mkdir(parents=True, exist_ok=True)
    for i in range(views):
        rgb = (scene.images[i].permute(1, 2, 0).clamp(0, 1).numpy() * 255).round().astype(np.uint8)
        Image.fromarray(rgb).save(photos / f"view_{i:03d}.jpg", quality=jpeg_quality)
    # every pixel at its exact depth, in world coordinates (one view at a time: fusion that keeps
    # every estimate and has no other view to test against)
    parts = [fuse_depth_maps(scene.depth[i:i + 1], scene.K[i:i + 1], scene.cam_T_world[i:i + 1],
                                     images=scene.images[i:i + 1], min_consistent=0) for i in range(views)]
    write_ply(out / "gt_points.ply", torch.cat([p.points for p in parts]), torch.cat([p.colors for p in parts]))
    return {"scene": str(out / "scene"), "photos": str(photos), "gt_points": str(out / "gt_points.ply"),
            "views": views, "size": [height, width], "seed": seed}
