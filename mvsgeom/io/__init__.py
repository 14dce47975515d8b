"""mvsgeom.io: every file format in and out; ``read_scene`` picks the reader of a scene folder.

Scene readers return a :class:`mvsgeom.Scene`; writers take one. Optional dependencies (OpenEXR,
h5py, lz4, webp) are imported when a format needs them and fail with a
:class:`MissingExtraError` naming the ``[data]`` extra.

| format name    | what                                                         | module        |
|----------------|--------------------------------------------------------------|---------------|
| ``mvsnet``     | ``images/``, ``cams/*_cam.txt``, ``pair.txt``, ``depths/*.pfm`` | ``mvsnet``    |
| ``release``    | A-TVSNet example folders ``i.jpg``, ``i_cam.npy``, ``0_gt.npy``  | ``release``   |
| ``demon_pairs``| ``NNNN.jpg``, ``NNNN.npy``, ``cam.txt``, ``poses.txt``          | ``demon_pairs``|
| ``deepmvs``    | ``images/*.png``, ``depths/*.exr``, ``poses/*.json``             | ``deepmvs``   |
| ``colmap``     | ``cameras.txt``, ``images.txt``, ``points3D.txt`` (ETH3D)        | ``colmap``    |
| ``demon_h5``   | DeMoN ``.h5`` (webp, lz4 float16 depth)                         | ``demon_h5``  |
| ``hololens``   | ``images/``, ``depth/`` (mm), ``K.txt``, camera-to-world ``poses.txt`` | ``hololens`` |
| ``middlebury_motorcycle`` | ``motorcycle_{left,right}.png``, ``motorcycle_disp.npz`` | ``middlebury`` |
| ``middlebury_par`` | multi-view ``*_par.txt`` (K, world-to-camera R, t) and its images | ``middlebury`` |

Also: PFM (``read_pfm`` / ``write_pfm``), PLY point clouds (``read_ply`` / ``write_ply``), PNG
images (``write_png``), scene contact sheets (``preview_panel``), ``atomic_write`` and
``remove_stale_temporaries``, EXIF and photo checks (``photos``). Nothing here runs a pipeline:
structure from motion, the per-view prediction folders and their fusion, training logs and the
sample folder are ``atvsnet.pipelines`` (``sfm``, ``predictions``, ``trainlog``, ``sample``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..core.scene import Scene
from ._common import MissingExtraError, PathLike, SceneFormatError, read_image, write_png
from .atomic import atomic_write, remove_stale_temporaries
from .cameras import SceneCameras, rescale_file_intrinsics
from .colmap import is_colmap, read_colmap, read_colmap_cameras
from .deepmvs import (
    is_deepmvs,
    list_deepmvs_sequences,
    read_deepmvs,
    read_deepmvs_cameras,
    read_exr,
    write_exr,
)
from .demon_h5 import is_demon_h5, list_demon_h5_sequences, read_demon_h5, write_demon_h5_view
from .demon_pairs import is_demon_pairs, read_demon_pairs, read_demon_pairs_cameras
from .hololens import is_hololens, parse_frames, read_hololens, read_hololens_cameras
from .mvsnet import (
    MVSNetCam,
    is_mvsnet,
    read_mvsnet,
    read_mvsnet_cam,
    read_mvsnet_cameras,
    read_pair,
    write_mvsnet,
    write_mvsnet_cam,
    write_pair,
)
from .middlebury import is_middlebury_motorcycle, read_middlebury_motorcycle
from .middlebury import is_middlebury_par, read_middlebury_par, read_middlebury_par_cameras
from .pfm import read_pfm, write_pfm
from .ply import PLYError, read_ply, write_ply
from .preview import colorize, depth_panel, error_map, preview_panel, tile_grid, to_uint8
from .release import is_release, read_release, read_release_cameras, write_release

__all__ = [
    "FORMATS",
    "SceneFormatError",
    "MissingExtraError",
    "SceneCameras",
    "detect_format",
    "find_scenes",
    "read_scene",
    "read_cameras",
    "rescale_file_intrinsics",
    "write_release",
    "read_mvsnet",
    "read_mvsnet_cameras",
    "read_mvsnet_cam",
    "write_mvsnet_cam",
    "read_pair",
    "write_pair",
    "write_mvsnet",
    "MVSNetCam",
    "read_pfm",
    "write_pfm",
    "read_release",
    "read_release_cameras",
    "read_demon_pairs",
    "read_demon_pairs_cameras",
    "read_deepmvs",
    "read_deepmvs_cameras",
    "list_deepmvs_sequences",
    "read_exr",
    "write_exr",
    "read_colmap",
    "read_colmap_cameras",
    "read_demon_h5",
    "list_demon_h5_sequences",
    "read_hololens",
    "read_hololens_cameras",
    "parse_frames",
    "write_demon_h5_view",
    "read_middlebury_motorcycle",
    "read_middlebury_par",
    "read_middlebury_par_cameras",
    "read_ply",
    "write_ply",
    "PLYError",
    "read_image",
    "write_png",
    "colorize",
    "error_map",
    "to_uint8",
    "tile_grid",
    "depth_panel",
    "preview_panel",
    "atomic_write",
    "remove_stale_temporaries",
]

# name -> (detector, scene reader, cameras reader or None); detection tries them in this order
FORMATS: dict[str, tuple[Any, Any, Any]] = {
    "demon_h5": (is_demon_h5, read_demon_h5, None),
    "mvsnet": (is_mvsnet, read_mvsnet, read_mvsnet_cameras),
    "colmap": (is_colmap, read_colmap, read_colmap_cameras),
    "deepmvs": (is_deepmvs, read_deepmvs, read_deepmvs_cameras),
    "demon_pairs": (is_demon_pairs, read_demon_pairs, read_demon_pairs_cameras),
    "release": (is_release, read_release, read_release_cameras),
    "hololens": (is_hololens, read_hololens, read_hololens_cameras),
    "middlebury_motorcycle": (is_middlebury_motorcycle, read_middlebury_motorcycle, None),
    "middlebury_par": (is_middlebury_par, read_middlebury_par, read_middlebury_par_cameras),
}


def detect_format(path: PathLike) -> str:
    """The format name of a scene folder / file (see ``FORMATS``).

    Raises:
        SceneFormatError: the path is missing or matches no format.
    """
    p = Path(path)
    if not p.exists():
        raise SceneFormatError(p, "missing scene path")
    for name, (detect, _, _) in FORMATS.items():
        if detect(p):
            return name
    raise SceneFormatError(
        p,
        "unrecognised scene format (looked for cams/*_cam.txt, cameras.txt + images.txt, "
        "poses/*.json, cam.txt + poses.txt, *_cam.npy, or a .h5 file)",
    )


def find_scenes(root: PathLike, *, format: str = "auto") -> list[Path]:
    """``[root]`` if it is a scene (of ``format``), else its sub-folders (or files) that are.

    Raises:
        ValueError: a missing path, an unknown format, or a folder that holds no scene.

    Example:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> d = Path(tempfile.mkdtemp())
        >>> write_mvsnet(d / "a", synthetic_scene(1, views=2, height=16, width=16, natural_textures=0))
        >>> [p.name for p in find_scenes(d)], find_scenes(d / "a") == [d / "a"]
        (['a'], True)
    """
    root = Path(root)
    if not root.exists():
        raise ValueError(f"{root} does not exist")
    if format != "auto" and format not in FORMATS:
        raise ValueError(f"unknown format {format!r}; known: {sorted(FORMATS)} or 'auto'")

    def is_scene(p: Path) -> bool:
        try:
            found = detect_format(p)
        except ValueError:
            return False
        return format == "auto" or found == format

    if is_scene(root) and not (format == "demon_h5" and root.is_dir()):
        return [root]
    subs = sorted(p for p in root.iterdir() if is_scene(p)) if root.is_dir() else []
    if not subs:
        raise ValueError(f"{root} is no {format if format != 'auto' else ''} scene and holds none")
    return subs


def _reader(path: PathLike, format: str, which: int):
    name = detect_format(path) if format == "auto" else format
    if name not in FORMATS:
        raise ValueError(f"unknown scene format {format!r}; known: {sorted(FORMATS)} or 'auto'")
    fn = FORMATS[name][which]
    if fn is None:
        raise ValueError(f"format {name!r} has no separate camera reader; use read_scene")
    return fn


def read_scene(path: PathLike, *, format: str = "auto", **options: Any) -> Scene:
    """Read a scene in any supported format.

    Args:
        path: scene folder (or ``.h5`` file).
        format: a name from ``FORMATS`` or ``"auto"`` (detected from the files present).
        **options: passed to the format's reader, e.g. ``views=``, ``dtype=``, ``load_depth=``
            (all readers), ``depth_line=`` / ``intrinsics_scale=`` (mvsnet), ``sequence=``
            (demon_h5), ``image_dir=`` (colmap).

    Example:
        >>> import tempfile
        >>> from mvsgeom.io import write_mvsnet
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> d = tempfile.mkdtemp()
        >>> write_mvsnet(d, synthetic_scene(1, views=2, height=32, width=40))
        >>> detect_format(d), read_scene(d).num_views
        ('mvsnet', 2)
    """
    return _reader(path, format, 1)(path, **options)


def read_cameras(
    path: PathLike, *, format: str = "auto", dtype: torch.dtype = torch.float32, **options: Any
) -> SceneCameras:
    """All cameras (names, K, poses, ranges, pair scores) of a stored scene, without images."""
    return _reader(path, format, 2)(path, dtype=dtype, **options)
