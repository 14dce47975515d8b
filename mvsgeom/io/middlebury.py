"""The Middlebury 2014 *Motorcycle* stereo pair as scikit-image ships it, as a two-view Scene.

``skimage.data.stereo_motorcycle()`` holds the left / right images (500, 741) RGB, 4x down-sampled
from the benchmark's default exposure, and the left view's ground-truth disparity in pixels
(non-finite where unknown). Its docstring gives the calibration for that size: focal
``f = 994.978`` px, principal point ``(311.193, 254.877)``, principal-point offset of the right
camera ``doffs = 31.086`` px (its ``cx`` is larger by that), baseline ``B = 193.001`` mm. So

    depth = f * B / (disparity + doffs)

and the rectified right camera is the left one translated by ``B`` along its ``+x`` axis:
``cam_T_world`` of the right view has translation ``(-B, 0, 0)`` (world = left camera). Depth is in
metres. Only the left view (view 0) has ground truth; the right view's depth is 0 (unknown).

The files are ``motorcycle_left.png``, ``motorcycle_right.png`` and ``motorcycle_disp.npz`` (one
array, read without unpickling) in scikit-image's data folder; they ship inside the wheel, so no
download is needed. Any folder holding these three files works too.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from ..scene import Scene
from ._common import PathLike, SceneFormatError, read_image, require_file

__all__ = ["MOTORCYCLE_CALIBRATION", "MOTORCYCLE_FILES", "is_middlebury_motorcycle", "read_middlebury_motorcycle"]

#: Calibration of the 4x down-sampled pair (scikit-image's docstring): pixels, and mm for the baseline.
MOTORCYCLE_CALIBRATION = {"focal": 994.978, "cx": 311.193, "cy": 254.877, "doffs": 31.086, "baseline_mm": 193.001}
MOTORCYCLE_FILES = ("motorcycle_left.png", "motorcycle_right.png", "motorcycle_disp.npz")


def is_middlebury_motorcycle(path: Path) -> bool:
    """A folder with the three files of :data:`MOTORCYCLE_FILES`."""
    return path.is_dir() and all((path / f).is_file() for f in MOTORCYCLE_FILES)


def _skimage_folder() -> Path:
    try:
        import skimage.data
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SceneFormatError("skimage", "the Middlebury motorcycle pair needs scikit-image "
                                          "(pip install mvsgeom-atvsnet[data]) or path= a folder with "
                                          f"{', '.join(MOTORCYCLE_FILES)}") from exc
    folder = Path(skimage.data.__file__).parent
    if not is_middlebury_motorcycle(folder):  # pragma: no cover - older scikit-image fetches it with pooch
        raise SceneFormatError(folder, f"scikit-image's data folder lacks {', '.join(MOTORCYCLE_FILES)} (this version "
                                       "downloads it with pooch, which needs the network); pass path= a local copy")
    return folder


def read_middlebury_motorcycle(path: PathLike | None = None, *, pixel_disparity_range: tuple[float, float] = (0.0, 64.0),
                               views: Sequence[int | str] | None = None, load_depth: bool = True,
                               dtype: torch.dtype = torch.float32) -> Scene:
    """Read the Motorcycle pair as a two-view :class:`Scene` with exact rectified cameras.

    Args:
        path: folder with :data:`MOTORCYCLE_FILES`; default scikit-image's own copy.
        pixel_disparity_range: stereo search range in pixels of the down-sampled pair, turned
            into both views' ``disparity_range`` (inverse depth ``(d_px + doffs) / (f B)``). The
            default ``0 .. 64`` is a search range like the benchmark's ``ndisp`` (not from the
            ground truth; the ground truth spans 7.2 .. 59.9 px).
        views: names (``"left"``, ``"right"``) or indices, in the order wanted (default both,
            the left view the reference).
        load_depth: attach the ground-truth depth.
        dtype: floating dtype of the tensors.

    Returns:
        :class:`Scene` with ``images (2, 3, 500, 741)``, ``K``, ``cam_T_world`` (world = left
        camera, metres), ``depth (2, 1, 500, 741)`` (view 1 all 0), names ``("left", "right")``.

    Raises:
        SceneFormatError: a file is missing or malformed (the message names it).

    Example:
        >>> s = read_middlebury_motorcycle()
        >>> s.num_views, s.size, float(s.cam_T_world[1, 0, 3])  # right camera at +0.193 m
        (2, (500, 741), -0.193001)
    """
    root = Path(path) if path is not None else _skimage_folder()
    if not root.is_dir():
        raise SceneFormatError(root, "path: expected a folder with " + ", ".join(MOTORCYCLE_FILES))
    left, right, disp_file = (require_file(root / f, name) for f, name in
                              zip(MOTORCYCLE_FILES, ("left image", "right image", "disparity file")))
    images = torch.stack([read_image(left, dtype=dtype), read_image(right, dtype=dtype)])  # (2, 3, H, W)
    _, _, H, W = images.shape
    try:
        with np.load(disp_file, allow_pickle=False) as z:
            if len(z.files) != 1:
                raise SceneFormatError(disp_file, f"expected one array, got {z.files}")
            disp = np.asarray(z[z.files[0]], dtype=np.float64)
    except (ValueError, OSError) as exc:
        raise SceneFormatError(disp_file, f"unreadable disparity file ({exc})") from None
    if disp.shape != (H, W):
        raise SceneFormatError(disp_file, f"disparity of shape {disp.shape} for images of size {(H, W)}")
    lo, hi = (float(v) for v in pixel_disparity_range)
    if not 0.0 <= lo < hi:
        raise ValueError(f"pixel_disparity_range: expected 0 <= lo < hi, got {pixel_disparity_range}")
    c = MOTORCYCLE_CALIBRATION
    f, doffs, B = c["focal"], c["doffs"], c["baseline_mm"] / 1000.0
    ok = np.isfinite(disp) & (disp + doffs > 0)
    depth0 = np.where(ok, f * B / np.where(ok, disp + doffs, 1.0), 0.0)
    K = torch.tensor([[[f, 0.0, c["cx"]], [0.0, f, c["cy"]], [0.0, 0.0, 1.0]]] * 2, dtype=torch.float64)
    K[1, 0, 2] += doffs
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[1, 0, 3] = -B
    depth = torch.zeros(2, 1, H, W, dtype=dtype)
    depth[0, 0] = torch.from_numpy(depth0).to(dtype)
    d_range = torch.tensor([(lo + doffs) / (f * B), (hi + doffs) / (f * B)], dtype=dtype).repeat(2, 1)
    scene = Scene(images, K.to(dtype), T.to(dtype), depth=depth if load_depth else None, disparity_range=d_range,
                  names=("left", "right"), source=str(root))
    if views is None:
        return scene
    index = []
    for v in views:
        if isinstance(v, str) and v in scene.names:
            index.append(scene.names.index(v))
        elif isinstance(v, int) and 0 <= v < 2:
            index.append(v)
        else:
            raise ValueError(f"views: {v!r} is not a view of the motorcycle pair (names {scene.names} or 0, 1)")
    return scene.select(index)
