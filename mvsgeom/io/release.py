"""The A-TVSNet release's example folders: ``i.jpg``, ``i_cam.npy``, ``0_gt.npy``.

``i_cam.npy`` is float64 ``(2, 4, 4)``: ``[0]`` the world-to-camera 4x4; ``[1]`` holds K in its
top-left 3x3, **at 1/4 of the image resolution**, and in its row 3 ``(disparity min,
disparity interval[, plane count])``. ``0_gt.npy`` is float32 ``(H, W, 1)`` (or ``(H, W)``) depth
of view 0, 0 = invalid; the other views have no ground truth (their depth is all 0).

The release samples planes ``d_min + i * interval`` for ``i < D`` (D = 128 unless row 3 gives
it), so the stored range is ``(d_min, d_min + D * interval)`` and
``planes_from_range(range, D, endpoint=False)`` gives the release's planes exactly.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import numpy as np
import torch

from ..core.scene import Scene
from ._common import PathLike, SceneFormatError, as_tensor, check_intrinsics, check_pose, load_npy
from ._common import read_depth_maps, require_dir, resolve_views
from .cameras import SceneCameras, read_scene_views, rescale_file_intrinsics

__all__ = [
    "read_release_cam",
    "read_release_cameras",
    "read_release",
    "write_release",
    "is_release",
]

RELEASE_NUM_PLANES = 128


def is_release(path: Path) -> bool:
    """A folder with ``<i>_cam.npy`` files."""
    return path.is_dir() and any(re.fullmatch(r"\d+_cam\.npy", f.name) for f in path.iterdir())


def read_release_cam(
    path: PathLike, *, num_planes: int = RELEASE_NUM_PLANES
) -> tuple[np.ndarray, np.ndarray, tuple[float, float]]:
    """``(cam_T_world (4, 4), K_quarter (3, 3), (d_min, d_max))`` from one ``i_cam.npy``."""
    p = Path(path)
    cam = load_npy(p, "camera array")
    if cam.shape != (2, 4, 4):
        raise SceneFormatError(p, f"camera array must have shape (2, 4, 4), got {cam.shape}")
    cam = cam.astype(np.float64)
    T = check_pose(cam[0], p, "world-to-camera matrix")
    K = check_intrinsics(cam[1, :3, :3].copy(), p, "intrinsic")
    d_min, interval, num = float(cam[1, 3, 0]), float(cam[1, 3, 1]), float(cam[1, 3, 2])
    if not (math.isfinite(d_min) and math.isfinite(interval)) or d_min < 0 or interval <= 0:
        raise SceneFormatError(
            p, f"row 3 must hold (disparity min >= 0, interval > 0), got ({d_min}, {interval})"
        )
    n = int(num) if num >= 1 and num == int(num) else num_planes
    return T, K, (d_min, d_min + n * interval)


def _names(root: Path) -> list[str]:
    names = sorted(
        (m.group(1) for f in root.iterdir() if (m := re.fullmatch(r"(\d+)_cam\.npy", f.name))),
        key=int,
    )
    if not names:
        raise SceneFormatError(root, "no <i>_cam.npy camera files")
    return names


def read_release_cameras(
    path: PathLike,
    *,
    num_planes: int = RELEASE_NUM_PLANES,
    intrinsics_scale: float = 4.0,
    intrinsics_rule: str = "naive",
    dtype: torch.dtype = torch.float32,
) -> SceneCameras:
    """All cameras of a release example folder; K brought to the image resolution."""
    root = Path(path)
    names = _names(root)
    cams = [read_release_cam(root / f"{n}_cam.npy", num_planes=num_planes) for n in names]
    K = rescale_file_intrinsics(
        as_tensor(np.stack([c[1] for c in cams]), torch.float64), intrinsics_scale, intrinsics_rule
    )
    T = as_tensor(np.stack([c[0] for c in cams]), torch.float64)
    rng = torch.tensor([c[2] for c in cams], dtype=torch.float64)
    return SceneCameras(tuple(names), K.to(dtype), T.to(dtype), rng.to(dtype), None)


def read_release(
    path: PathLike,
    *,
    views: Sequence[int | str] | None = None,
    load_depth: bool = True,
    num_planes: int = RELEASE_NUM_PLANES,
    intrinsics_scale: float = 4.0,
    intrinsics_rule: str = "naive",
    dtype: torch.dtype = torch.float32,
) -> Scene:
    """Read a release example folder.

    Args:
        path: folder with ``0.jpg, 1.jpg, ...``, ``0_cam.npy, ...`` and optional ``0_gt.npy``.
        views: names (``"0"``) or indices to load, default all.
        load_depth: read ``<i>_gt.npy`` where present.
        num_planes: plane count D when row 3 of the camera does not give one.
        intrinsics_scale: image size / size of the stored K (4: the release stores K at 1/4).
        intrinsics_rule: ``"naive"`` (K[:2] *= 4, how the release made its quarter K) or
            ``"area"`` (``mvsgeom.scale_intrinsics``).
        dtype: floating dtype.

    Example:
        >>> import numpy as np, tempfile, os
        >>> from PIL import Image
        >>> d = tempfile.mkdtemp()
        >>> cam = np.zeros((2, 4, 4)); cam[0] = np.eye(4)
        >>> cam[1, :3, :3] = [[20, 0, 4], [0, 20, 3], [0, 0, 1]]; cam[1, 3, :2] = (0.1, 0.01)
        >>> for i in range(2):
        ...     np.save(os.path.join(d, f"{i}_cam.npy"), cam)
        ...     Image.new("RGB", (32, 24)).save(os.path.join(d, f"{i}.jpg"))
        >>> s = read_release(d)
        >>> s.K[0, 0, 0].item(), s.images.shape
        (80.0, torch.Size([2, 3, 24, 32]))
    """
    root = require_dir(path, "example folder")
    cams = read_release_cameras(
        root,
        num_planes=num_planes,
        intrinsics_scale=intrinsics_scale,
        intrinsics_rule=intrinsics_rule,
        dtype=dtype,
    )
    idx = resolve_views(cams.names, views, root)

    def depth(names: list[str], size: tuple[int, int]) -> torch.Tensor | None:
        if not (load_depth and any((root / f"{n}_gt.npy").exists() for n in names)):
            return None
        read = partial(_read_depth, size=size)
        return read_depth_maps(root, names, "_gt.npy", read, size, dtype=dtype)

    return read_scene_views(cams, idx, root, depth, dtype=dtype, source=root)


def _read_depth(f: Path, size: tuple[int, int]) -> np.ndarray:
    """``<i>_gt.npy``: floating ``(H, W, 1)`` or ``(H, W)`` depth of its image's size, as float64."""
    d = load_npy(f, "ground-truth depth")
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.shape != size:
        raise SceneFormatError(
            f, f"depth must be ({size[0]}, {size[1]}, 1) like its image, got {d.shape}"
        )
    if not np.issubdtype(d.dtype, np.floating):
        raise SceneFormatError(f, f"depth must be floating, got {d.dtype}")
    return d.astype(np.float64)


def write_release(
    path: PathLike,
    scene: Scene,
    *,
    num_planes: int = RELEASE_NUM_PLANES,
    intrinsics_scale: float = 4.0,
) -> None:
    """Write a Scene as a release example folder (``i.png``, ``i_cam.npy``, ``i_gt.npy``).

    K is stored at ``1 / intrinsics_scale`` of the image (naive rule, as the release does);
    row 3 holds ``(d_min, (d_max - d_min) / num_planes, num_planes)`` when the scene has a
    ``disparity_range``; every view with depth gets ``i_gt.npy``.
    """
    from ._common import write_png

    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    for i in range(scene.num_views):
        cam = np.zeros((2, 4, 4))
        cam[0] = scene.cam_T_world[i].detach().cpu().double().numpy()
        K = scene.K[i].detach().cpu().double().numpy().copy()
        K[:2] /= intrinsics_scale
        cam[1, :3, :3] = K
        if scene.disparity_range is not None:
            lo, hi = (float(x) for x in scene.disparity_range[i].double())
            cam[1, 3, :3] = (lo, (hi - lo) / num_planes, num_planes)
        else:
            cam[1, 3, :3] = (0.0, 1.0 / num_planes, num_planes)
        np.save(root / f"{i}_cam.npy", cam)
        write_png(root / f"{i}.png", scene.images[i])
        if scene.depth is not None and bool((scene.depth[i] > 0).any()):
            np.save(
                root / f"{i}_gt.npy", scene.depth[i, 0].detach().cpu().float().numpy()[..., None]
            )
