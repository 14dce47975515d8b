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

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mvsgeom import fuse_depth_maps
from mvsgeom.core.checks import check_memory
from mvsgeom.io import write_mvsnet, write_ply
from mvsgeom.synthetic import synthetic_scene
from mvsgeom.synthetic.scenes import render_memory

__all__ = ["write_sample", "check_sample", "sample_memory", "SAMPLE_OPTIONS"]

#: synthetic_scene options of the sample (photo-textured, SfM-friendly baselines).
SEED, VIEWS, SIZE = 3, 12, (240, 320)  # the sample's defaults (``atvsnet sample``'s too)
SAMPLE_OPTIONS = dict(natural_textures=1.0, baseline=(0.1, 0.3))


def sample_memory(*, views: int, height: int, width: int) -> int:
    """Estimated peak bytes of :func:`write_sample` (the render, ``scenes.render_memory``).

    Example:
        >>> round(sample_memory(views=12, height=240, width=320) / 2**20)
        853
    """
    return render_memory(views=views, height=height, width=width)


def check_sample(
    out: str | Path,
    *,
    seed: int = SEED,
    views: int = VIEWS,
    height: int = SIZE[0],
    width: int = SIZE[1],
    jpeg_quality: int = 95,
) -> Path:
    """Refuse what :func:`write_sample` cannot do well, naming the ``atvsnet sample`` flag: counts that
    are no ints, ``views < 2``, a size below 8x8, a negative seed, a render that would not fit in
    the available memory (with the estimate), or an ``out`` that is a file or a non-empty folder.
    Returns ``Path(out)``.

    Example:
        >>> check_sample("new-folder", views=1)
        Traceback (most recent call last):
        ValueError: --views must be an int >= 2, got 1
    """
    for flag, value, least in (
        ("--views", views, 2),
        ("--size", height, 8),
        ("--size", width, 8),
        ("--seed", seed, 0),
        ("jpeg_quality", jpeg_quality, 1),
    ):
        if not isinstance(value, int) or isinstance(value, bool) or value < least:
            what = f"{height}x{width}" if flag == "--size" else repr(value)
            raise ValueError(
                f"{flag} must be {'at least 8x8' if flag == '--size' else f'an int >= {least}'}, "
                f"got {what}"
            )
    if jpeg_quality > 100:
        raise ValueError(f"jpeg_quality must be in 1..100, got {jpeg_quality}")
    check_memory(
        sample_memory(views=views, height=height, width=width),
        what=f"rendering {views} views of {height}x{width}",
        flag="--size / --views",
    )
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise ValueError(
            f"--out {out}: is a dangling symlink (to {os.readlink(out)}); pick a folder"
        )
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: is a file, but a folder is needed")
    if out.is_dir() and any(out.iterdir()):
        raise ValueError(
            f"--out {out}: is not empty; a sample is written into a new or empty folder "
            "(so no older sample's views mix in): pick another --out or remove it"
        )
    return out


def write_sample(
    out: str | Path,
    *,
    seed: int = SEED,
    views: int = VIEWS,
    height: int = SIZE[0],
    width: int = SIZE[1],
    jpeg_quality: int = 95,
) -> dict[str, Any]:
    """Render a sample scene and write ``scene/``, ``photos/`` and ``gt_points.ply`` under ``out``.

    ``out`` must be new or an empty folder (a sample is written whole, never mixed with an older
    one), and the render must fit in memory (:func:`check_sample`: errors name the flag of
    ``atvsnet sample``).

    Returns:
        ``{"scene", "photos", "gt_points", "views", "size", "seed"}`` (paths as strings).

    Example:
        >>> import tempfile
        >>> info = write_sample(tempfile.mkdtemp(), views=2, height=24, width=32)
        >>> len(list(Path(info["photos"]).glob("*.jpg"))), info["size"]
        (2, [24, 32])
    """
    from PIL import Image

    out = check_sample(
        out, seed=seed, views=views, height=height, width=width, jpeg_quality=jpeg_quality
    )
    scene = synthetic_scene(
        seed, views=views, height=height, width=width, dtype=torch.float64, **SAMPLE_OPTIONS
    )
    write_mvsnet(out / "scene", scene.replace(extras={}))
    photos = out / "photos"
    photos.mkdir(parents=True, exist_ok=True)
    for i in range(views):
        rgb = (scene.images[i].permute(1, 2, 0).clamp(0, 1).numpy() * 255).round().astype(np.uint8)
        Image.fromarray(rgb).save(photos / f"view_{i:03d}.jpg", quality=jpeg_quality)
    # every pixel at its exact depth, in world coordinates (one view at a time: fusion that keeps
    # every estimate and has no other view to test against)
    parts = [
        fuse_depth_maps(
            scene.depth[i : i + 1],
            scene.K[i : i + 1],
            scene.cam_T_world[i : i + 1],
            images=scene.images[i : i + 1],
            min_consistent=0,
        )
        for i in range(views)
    ]
    write_ply(
        out / "gt_points.ply",
        torch.cat([p.points for p in parts]),
        torch.cat([p.colors for p in parts]),
    )
    return {
        "scene": str(out / "scene"),
        "photos": str(photos),
        "gt_points": str(out / "gt_points.ply"),
        "views": views,
        "size": [height, width],
        "seed": seed,
    }
