"""Readers and writers of the scene formats users bring; ``read_scene`` picks one.

| format name    | what                                                         | module        |
|----------------|--------------------------------------------------------------|---------------|
| ``mvsnet``     | ``images/``, ``cams/*_cam.txt``, ``pair.txt``, ``depths/*.pfm`` | ``mvsnet``    |
| ``release``    | A-TVSNet example folders ``i.jpg``, ``i_cam.npy``, ``0_gt.npy``  | ``release``   |
| ``demon_pairs``| ``NNNN.jpg``, ``NNNN.npy``, ``cam.txt``, ``poses.txt``          | ``demon_pairs``|
| ``deepmvs``    | ``images/*.png``, ``depths/*.exr``, ``poses/*.json``             | ``deepmvs``   |
| ``colmap``     | ``cameras.txt``, ``images.txt``, ``points3D.txt`` (ETH3D)        | ``colmap``    |
| ``demon_h5``   | DeMoN ``.h5`` (webp, lz4 float16 depth)                         | ``demon_h5``  |
| ``middlebury_motorcycle`` | ``motorcycle_{left,right}.png``, ``motorcycle_disp.npz`` (scikit-image's copy) | ``middlebury`` |
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..scene import Scene
from ._common import MissingExtraError, PathLike, SceneFormatError
from .cameras import SceneCameras, rescale_file_intrinsics
from .colmap import is_colmap, read_colmap, read_colmap_cameras
from .deepmvs import is_deepmvs, list_deepmvs_sequences, read_deepmvs, read_deepmvs_cameras, read_exr, write_exr
from .demon_h5 import is_demon_h5, list_demon_h5_sequences, read_demon_h5, write_demon_h5_view
from .demon_pairs import is_demon_pairs, read_demon_pairs, read_demon_pairs_cameras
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
from .pfm import read_pfm, write_pfm
from .release import is_release, read_release, read_release_cameras, write_release

__all__ = [
    "FORMATS", "SceneFormatError", "MissingExtraError", "SceneCameras", "detect_format", "read_scene",
    "read_cameras", "rescale_file_intrinsics",
    "write_release", "read_mvsnet", "read_mvsnet_cameras", "read_mvsnet_cam", "write_mvsnet_cam", "read_pair", "write_pair",
    "write_mvsnet", "MVSNetCam", "read_pfm", "write_pfm", "read_release", "read_release_cameras",
    "read_demon_pairs", "read_demon_pairs_cameras", "read_deepmvs", "read_deepmvs_cameras",
    "list_deepmvs_sequences", "read_exr", "write_exr", "read_colmap", "read_colmap_cameras",
    "read_demon_h5", "list_demon_h5_sequences", "write_demon_h5_view", "read_middlebury_motorcycle",
]

# name -> (detector, scene reader, cameras reader or None); detection tries them in this order
FORMATS: dict[str, tuple[Any, Any, Any]] = {
    "demon_h5": (is_demon_h5, read_demon_h5, None),
    "mvsnet": (is_mvsnet, read_mvsnet, read_mvsnet_cameras),
    "colmap": (is_colmap, read_colmap, read_colmap_cameras),
    "deepmvs": (is_deepmvs, read_deepmvs, read_deepmvs_cameras),
    "demon_pairs": (is_demon_pairs, read_demon_pairs, read_demon_pairs_cameras),
    "release": (is_release, read_release, read_release_cameras),
    "middlebury_motorcycle": (is_middlebury_motorcycle, read_middlebury_motorcycle, None),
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
    raise SceneFormatError(p, "unrecognised scene format (looked for cams/*_cam.txt, cameras.txt + images.txt, "
                              "poses/*.json, cam.txt + poses.txt, *_cam.npy, or a .h5 file)")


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
        >>> from atvsnet.data import synthetic_scene, write_mvsnet
        >>> d = tempfile.mkdtemp()
        >>> write_mvsnet(d, synthetic_scene(1, views=2, height=32, width=40))
        >>> detect_format(d), read_scene(d).num_views
        ('mvsnet', 2)
    """
    return _reader(path, format, 1)(path, **options)


def read_cameras(path: PathLike, *, format: str = "auto", dtype: torch.dtype = torch.float32,
                 **options: Any) -> SceneCameras:
    """All cameras (names, K, poses, ranges, pair scores) of a stored scene, without images."""
    return _reader(path, format, 2)(path, dtype=dtype, **options)
