"""The one multi-view scene container that every reader, the renderer and the datasets produce.

Convention:
    * ``images (V, 3, H, W)`` floating, RGB in [0, 1] (augmentation may leave that range);
    * ``K (V, 3, 3)`` pixels, integer pixel centres (pixel (0, 0) is the centre of the
      top-left pixel);
    * ``cam_T_world (V, 4, 4)`` world to camera, OpenCV axes (x right, y down, z forward);
    * ``depth (V, 1, H, W)`` z along each camera's optical axis, ``0`` = unknown;
    * ``disparity_range (V, 2)`` the plane range ``(d_min, d_max)`` in inverse depth of each
      view, as a plane protocol (``mvsgeom.core.ranges``) or the file gave it;
    * view 0 is the reference wherever a scene is a training / evaluation sample.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch

from .disparity import depth_to_disparity

__all__ = ["Scene"]


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ValueError(f"Scene: {message}")


def map_tensors(
    obj: Any,
    fn: Callable[[torch.Tensor], torch.Tensor],
    *,
    skip: tuple[str, ...] = (),
    **changes: Any,
) -> Any:
    """A copy of the dataclass ``obj`` (a :class:`Scene` or a batch of them) with ``fn`` applied to
    each of its tensor fields but those named in ``skip`` (None fields stay None) and to each
    extra; ``changes`` replace fields as they are."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name not in skip and f.name not in changes and torch.is_tensor(value):
            changes[f.name] = fn(value)
    changes.setdefault("extras", {k: fn(v) for k, v in obj.extras.items()})
    return dataclasses.replace(obj, **changes)


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """V calibrated views of one scene, with optional ground truth.

    Args:
        images: ``(V, 3, H, W)`` floating RGB in [0, 1].
        K: ``(V, 3, 3)`` intrinsics in pixels (integer pixel centres).
        cam_T_world: ``(V, 4, 4)`` world-to-camera extrinsics (OpenCV axes).
        depth: optional ``(V, 1, H, W)`` depth (z along the optical axis), 0 = unknown.
        disparity_range: optional ``(V, 2)`` plane range ``(d_min, d_max)`` in inverse depth.
        names: view names (file stems), one per view; defaults to ``"0", "1", ...``.
        pair_scores: optional ``(V, V)`` neighbour scores (``pair.txt``): row i scores view j
            as a source for reference i; 0 = not listed.
        points: optional ``(P, 3)`` sparse world points (SfM), for the sparse plane protocol.
        point_visibility: optional ``(V, P)`` bool, point p observed in view v.
        extras: per-view extra maps with leading dimension V (the synthetic renderer puts
            ``"object_id" (V, 1, H, W)`` and, with noise, ``"images_clean" (V, 3, H, W)``).
        source: where the scene came from (a path or ``"synthetic:<seed>"``).

    Example:
        >>> import torch
        >>> s = Scene(torch.zeros(2, 3, 4, 5), torch.eye(3).repeat(2, 1, 1),
        ...           torch.eye(4).repeat(2, 1, 1))
        >>> s.num_views, s.size, s.names
        (2, (4, 5), ('0', '1'))
        >>> s.select([1]).num_views
        1
    """

    images: torch.Tensor
    K: torch.Tensor
    cam_T_world: torch.Tensor
    depth: torch.Tensor | None = None
    disparity_range: torch.Tensor | None = None
    names: tuple[str, ...] = ()
    pair_scores: torch.Tensor | None = None
    points: torch.Tensor | None = None
    point_visibility: torch.Tensor | None = None
    extras: Mapping[str, torch.Tensor] = dataclasses.field(default_factory=dict)
    source: str | None = None

    def __post_init__(self) -> None:
        im = self.images
        _check(
            torch.is_tensor(im) and im.ndim == 4 and im.shape[1] == 3,
            f"images must be (V, 3, H, W), got {tuple(im.shape) if torch.is_tensor(im) else type(im)}",
        )
        _check(im.is_floating_point(), f"images must be floating, got {im.dtype}")
        V, _, H, W = im.shape
        _check(V >= 1, "a scene needs at least one view")
        _check(
            torch.is_tensor(self.K) and tuple(self.K.shape) == (V, 3, 3),
            f"K must be ({V}, 3, 3) for images {tuple(im.shape)}, got {tuple(self.K.shape)}",
        )
        _check(
            torch.is_tensor(self.cam_T_world) and tuple(self.cam_T_world.shape) == (V, 4, 4),
            f"cam_T_world must be ({V}, 4, 4), got {tuple(self.cam_T_world.shape)}",
        )
        if self.depth is not None:
            _check(
                tuple(self.depth.shape) == (V, 1, H, W),
                f"depth must be ({V}, 1, {H}, {W}), got {tuple(self.depth.shape)}",
            )
        if self.disparity_range is not None:
            _check(
                tuple(self.disparity_range.shape) == (V, 2),
                f"disparity_range must be ({V}, 2), got {tuple(self.disparity_range.shape)}",
            )
        if self.pair_scores is not None:
            _check(
                tuple(self.pair_scores.shape) == (V, V),
                f"pair_scores must be ({V}, {V}), got {tuple(self.pair_scores.shape)}",
            )
        if self.point_visibility is not None:
            _check(self.points is not None, "point_visibility given without points")
            _check(
                tuple(self.point_visibility.shape) == (V, self.points.shape[0]),
                f"point_visibility must be ({V}, {self.points.shape[0]}), "
                f"got {tuple(self.point_visibility.shape)}",
            )
        if self.points is not None:
            _check(
                self.points.ndim == 2 and self.points.shape[1] == 3,
                f"points must be (P, 3), got {tuple(self.points.shape)}",
            )
        for key, value in self.extras.items():
            _check(
                torch.is_tensor(value) and value.ndim >= 1 and value.shape[0] == V,
                f"extras[{key!r}] must have leading dimension {V}",
            )
        names = tuple(str(n) for n in self.names) if self.names else tuple(str(i) for i in range(V))
        _check(len(names) == V, f"{len(names)} names for {V} views")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "extras", dict(self.extras))

    # ------------------------------------------------------------------------------------------
    @property
    def num_views(self) -> int:
        """Number of views V."""
        return self.images.shape[0]

    @property
    def size(self) -> tuple[int, int]:
        """Image size ``(H, W)``."""
        return (self.images.shape[-2], self.images.shape[-1])

    def replace(self, **changes: Any) -> Scene:
        """A copy with some fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def select(self, views: Sequence[int | str]) -> Scene:
        """The scene restricted to (and reordered by) ``views``, given as indices or names.

        ``pair_scores`` is restricted to the chosen rows and columns; points stay, their
        visibility follows the views.
        """
        idx = [self.names.index(v) if isinstance(v, str) else int(v) for v in views]
        _check(len(idx) >= 1, "select() needs at least one view")
        index = torch.tensor(idx, dtype=torch.long, device=self.images.device)

        def take(t: torch.Tensor) -> torch.Tensor:
            return t.index_select(0, index.to(t.device))

        ps = self.pair_scores
        if ps is not None:
            i = index.to(ps.device)
            ps = ps.index_select(0, i).index_select(1, i)
        names = tuple(self.names[i] for i in idx)
        return map_tensors(self, take, skip=("points",), names=names, pair_scores=ps)

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Scene:
        """Move every tensor to ``device``; cast floating tensors to ``dtype`` (if given)."""

        def move(t: torch.Tensor) -> torch.Tensor:
            if dtype is not None and t.is_floating_point():
                return t.to(device=device, dtype=dtype)
            return t.to(device=device)

        return map_tensors(self, move)

    @property
    def disparity(self) -> torch.Tensor | None:
        """``(V, 1, H, W)`` ground-truth inverse depth (0 where the depth is unknown)."""
        if self.depth is None:
            return None
        return depth_to_disparity(self.depth)[0]

    def __repr__(self) -> str:
        V, _, H, W = self.images.shape
        has = [
            f
            for f in ("depth", "disparity_range", "pair_scores", "points")
            if getattr(self, f) is not None
        ]
        return (
            f"Scene(V={V}, H={H}, W={W}, dtype={self.images.dtype}, names={list(self.names)}, "
            f"has={has}, extras={sorted(self.extras)}, source={self.source!r})"
        )
