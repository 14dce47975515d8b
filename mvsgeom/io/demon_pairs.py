"""DeMoN pairs in the layout of DPSNet's converted test data (``shared/data/demon-pairs``).

Per folder: ``0000.jpg, 0001.jpg, ...`` (view 0000 the reference), ``0000.npy, ...`` float32
``(H, W)`` metric depth (z; 0 or non-finite = none), ``cam.txt`` one 3x3 K in pixels shared by all
views, ``poses.txt`` one line of 12 numbers per view: the 3x4 world-to-camera ``[R | t]``,
row-major.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import numpy as np
import torch

from ..core.scene import Scene
from ._common import PathLike, SceneFormatError, as_tensor, load_npy, read_depth_maps
from ._common import read_intrinsics_file, read_pose_lines, require_dir, resolve_views
from .cameras import SceneCameras, read_scene_views

__all__ = ["read_demon_pairs_cameras", "read_demon_pairs", "is_demon_pairs"]


def is_demon_pairs(path: Path) -> bool:
    """A folder with ``cam.txt`` and ``poses.txt``."""
    return path.is_dir() and (path / "cam.txt").is_file() and (path / "poses.txt").is_file()


def _names(root: Path) -> list[str]:
    names = sorted(
        {f.stem for f in root.iterdir() if re.fullmatch(r"\d+\.(jpg|jpeg|png)", f.name, re.I)}
    )
    if not names:
        raise SceneFormatError(root, "no NNNN.jpg images")
    return names


def read_demon_pairs_cameras(path: PathLike, *, dtype: torch.dtype = torch.float32) -> SceneCameras:
    """Cameras of a demon-pairs folder."""
    root = Path(path)
    names = _names(root)
    K = read_intrinsics_file(root / "cam.txt")
    poses = read_pose_lines(root / "poses.txt", len(names), numbers=12)
    Kt = as_tensor(np.repeat(K[None], len(names), axis=0), dtype)
    return SceneCameras(tuple(names), Kt, as_tensor(poses, dtype), None, None)


def read_demon_pairs(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    load_depth: bool = True,
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read a demon-pairs folder.

    Args:
        path: the pair folder.
        views: names (``"0000"``) or indices, default all.
        load_depth: read ``NNNN.npy`` where present.
        dtype: floating dtype.

    Example:
        >>> from pathlib import Path
        >>> p = Path(__file__).parents[3].parent / "shared/data/demon-pairs/mvs_test_00000"
        >>> s = read_demon_pairs(p) if p.is_dir() else None
        >>> s is None or tuple(s.images.shape) == (2, 3, 480, 640)
        True
    """
    root = require_dir(path, "demon-pairs folder")
    cams = read_demon_pairs_cameras(root, dtype=dtype)
    idx = resolve_views(cams.names, views, root)

    def depth(names: list[str], size: tuple[int, int]) -> torch.Tensor | None:
        if not load_depth:
            return None
        return read_depth_maps(
            root, names, ".npy", partial(_read_depth, size=size), size, dtype=dtype
        )

    return read_scene_views(cams, idx, root, depth, dtype=dtype, source=root)


def _read_depth(f: Path, size: tuple[int, int]) -> np.ndarray:
    """``NNNN.npy``: floating ``(H, W)`` depth of its image's size, as float64."""
    d = load_npy(f, "depth")
    if d.shape != size or not np.issubdtype(d.dtype, np.floating):
        raise SceneFormatError(
            f, f"depth must be floating {size} like its image, got {d.dtype} {d.shape}"
        )
    return d.astype(np.float64)
