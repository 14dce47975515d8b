"""Per-view depth predictions on disk, and their fusion into one coloured point cloud.

The layout that ``atvsnet predict`` and ``atvsnet reconstruct`` write: ``DIR/depth/NAME.pfm`` and
``DIR/confidence/NAME.pfm`` per reference view ``NAME``, at the scene's image size.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from ..fusion import FusedCloud, fuse_depth_maps
from ..scene import Scene
from ..splat import splat_points
from ._common import PathLike, write_png
from .pfm import read_pfm, write_pfm
from .ply import write_ply

__all__ = ["write_prediction", "has_prediction", "read_predictions", "fuse_predictions"]


def write_prediction(folder: PathLike, name: str, depth: torch.Tensor, confidence: torch.Tensor) -> None:
    """Write ``(H, W)`` maps as ``folder/depth/NAME.pfm`` and ``folder/confidence/NAME.pfm`` (float32, atomically).

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> write_prediction(d, "v0", torch.full((4, 6), 2.0), torch.ones(4, 6))
        >>> has_prediction(d, "v0"), read_predictions(d, ["v0"])[0].shape
        (True, torch.Size([1, 1, 4, 6]))
    """
    for sub, x in (("depth", depth), ("confidence", confidence)):
        (Path(folder) / sub).mkdir(parents=True, exist_ok=True)
        write_pfm(Path(folder) / sub / f"{name}.pfm", x.detach().float().cpu().numpy())


def has_prediction(folder: PathLike, name: str) -> bool:
    """Whether both maps of view ``name`` are in ``folder``."""
    return all((Path(folder) / sub / f"{name}.pfm").is_file() for sub in ("depth", "confidence"))


def read_predictions(folder: PathLike, names: Sequence[str], *,
                     size: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The depths and confidences ``(V, 1, H, W)`` (float32) of views ``names``; a missing confidence
    file reads as ones. ``size``: the ``(H, W)`` every map must have (ValueError naming the file)."""
    folder = Path(folder)
    depths, confs = [], []
    for n in names:
        d = torch.from_numpy(read_pfm(folder / "depth" / f"{n}.pfm").copy())
        if size is not None and tuple(d.shape) != tuple(size):
            raise ValueError(f"{folder / 'depth' / (n + '.pfm')}: {tuple(d.shape)} but the scene's images are {size}")
        c = folder / "confidence" / f"{n}.pfm"
        depths.append(d[None])
        confs.append(torch.from_numpy(read_pfm(c).copy())[None] if c.exists() else torch.ones_like(d)[None])
    return torch.stack(depths), torch.stack(confs)


def fuse_predictions(scene: Scene, folder: PathLike, ply: PathLike, *, preview: PathLike | None = None,
                     binary: bool = True, **thresholds: Any) -> FusedCloud:
    """Fuse the predictions in ``folder`` of every view of ``scene`` (by ``scene.names``) into ``ply``.

    ``mvsgeom.fuse_depth_maps`` in float64 with ``thresholds``, coloured by the scene's images;
    ``preview``: also a PNG of view 0's image beside the cloud splatted into its camera
    (``mvsgeom.splat_points``).

    Example:
        >>> import tempfile
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> s = synthetic_scene(0, views=3, height=24, width=32, natural_textures=0, dtype=torch.float64)
        >>> d = Path(tempfile.mkdtemp())
        >>> for i, name in enumerate(s.names):
        ...     write_prediction(d, name, s.depth[i, 0], torch.ones(24, 32))
        >>> cloud = fuse_predictions(s, d, d / "fused.ply", preview=d / "preview.png")
        >>> len(cloud) > 0, (d / "preview.png").is_file()
        (True, True)
    """
    depths, confs = read_predictions(folder, scene.names, size=scene.size)
    images = scene.images.double()
    cloud = fuse_depth_maps(depths.double(), scene.K.double(), scene.cam_T_world.double(), confidence=confs.double(),
                            images=images, **thresholds)
    Path(ply).parent.mkdir(parents=True, exist_ok=True)
    write_ply(ply, cloud.points, cloud.colors, binary=binary)
    if preview is not None:
        img, _ = splat_points(cloud.points, cloud.colors, scene.K[0].double(), scene.cam_T_world[0].double(),
                              scene.size)
        write_png(preview, torch.cat([images[0], img], -1))
    return cloud
