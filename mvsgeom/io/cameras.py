"""Cameras of a scene without its images: what the datasets index before they load views."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from ..core.camera import scale_intrinsics
from ..core.scene import Scene
from ._common import read_images

__all__ = ["SceneCameras", "rescale_file_intrinsics", "select_scene"]


@dataclasses.dataclass(frozen=True, eq=False)
class SceneCameras:
    """The calibration of all views of a stored scene, in file order.

    Args:
        names: view names (the stems the reader's ``views=`` accepts).
        K: ``(V, 3, 3)`` intrinsics in pixels of the stored images.
        cam_T_world: ``(V, 4, 4)`` world to camera.
        disparity_range: optional ``(V, 2)`` ``(d_min, d_max)`` from the camera file.
        pair_scores: optional ``(V, V)`` neighbour scores (0 = not listed).
    """

    names: tuple[str, ...]
    K: torch.Tensor
    cam_T_world: torch.Tensor
    disparity_range: torch.Tensor | None = None
    pair_scores: torch.Tensor | None = None

    @property
    def num_views(self) -> int:
        return len(self.names)


def rescale_file_intrinsics(K: torch.Tensor, scale: float, rule: str) -> torch.Tensor:
    """Intrinsics stored for an image ``1/scale`` the size, brought to the stored image size.

    Args:
        K: ``(..., 3, 3)``.
        scale: image size / size the file's K was written for (4 for "K at 1/4").
        rule: ``"naive"`` multiplies fx, fy, cx, cy by ``scale`` (how MVSNet and the A-TVSNet
            release derive their quarter-resolution K); ``"area"`` uses
            ``mvsgeom.scale_intrinsics`` (``x' = s (x + 0.5) - 0.5``), right for a K that was
            itself made with the area rule.
    """
    if scale == 1:
        return K
    if rule == "naive":
        K = K.clone()
        K[..., :2, :] *= scale
        return K
    if rule == "area":
        flat = K.reshape(-1, 3, 3)
        return scale_intrinsics(flat, float(scale)).reshape(K.shape)
    raise ValueError(f"intrinsics rule must be 'naive' or 'area', got {rule!r}")


def select_scene(
    cams: SceneCameras,
    idx: Sequence[int],
    images: torch.Tensor,
    *,
    depth: torch.Tensor | None = None,
    source: object = None,
) -> Scene:
    """The :class:`Scene` of the views ``idx`` of ``cams`` (file order positions), given their
    ``images`` and optional ``depth``: cameras, ranges and names taken at ``idx``, pair scores
    restricted to those rows and columns."""
    sel = torch.tensor(list(idx))
    rng, ps = cams.disparity_range, cams.pair_scores
    return Scene(
        images,
        cams.K[sel],
        cams.cam_T_world[sel],
        depth=depth,
        disparity_range=None if rng is None else rng[sel],
        names=tuple(cams.names[i] for i in idx),
        pair_scores=None if ps is None else ps[sel][:, sel],
        source=None if source is None else str(source),
    )


def read_scene_views(
    cams: SceneCameras,
    idx: Sequence[int],
    image_folder: Path,
    depth: Callable[[list[str], tuple[int, int]], torch.Tensor | None] | None = None,
    *,
    dtype: torch.dtype,
    source: object = None,
) -> Scene:
    """The :class:`Scene` of the views ``idx`` of ``cams`` (file order positions, as
    :func:`resolve_views` gives them): a reader's last step once it has the cameras.

    The images are ``image_folder/<name>.*`` (:func:`read_images`), the depth maps
    ``depth(names, size)`` (``size`` the images' ``(H, W)``; ``None``, or a ``depth`` that
    returns ``None``: no depth), the cameras and ``source`` those of :func:`select_scene`.
    """
    names = [cams.names[i] for i in idx]
    images = read_images(image_folder, names, dtype=dtype)
    maps = None if depth is None else depth(names, tuple(images.shape[-2:]))
    return select_scene(cams, idx, images, depth=maps, source=source)
