"""A batch of scenes: ``collate_scenes`` stacks :class:`~mvsgeom.core.scene.Scene` s into ``(B, V, ...)``."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch

from .disparity import depth_to_disparity
from .ranges import planes_from_range
from .scene import Scene, map_tensors

__all__ = ["SceneBatch", "collate_scenes"]


@dataclasses.dataclass(frozen=True, eq=False)
class SceneBatch:
    """B scenes of V views each, view 0 the reference: the ``(B, V, ...)`` stack of :class:`Scene`.

    Attributes:
        images: ``(B, V, 3, H, W)``.
        K: ``(B, V, 3, 3)``.
        cam_T_world: ``(B, V, 4, 4)``.
        depth: ``(B, V, 1, H, W)`` or None (None unless every scene has depth).
        disparity_range: ``(B, V, 2)`` or None.
        names: per scene, its view names.
        sources: per scene, where it came from.
        extras: ``(B, V, ...)`` stacks of the extras every scene has with equal shapes.
    """

    images: torch.Tensor
    K: torch.Tensor
    cam_T_world: torch.Tensor
    depth: torch.Tensor | None = None
    disparity_range: torch.Tensor | None = None
    names: tuple[tuple[str, ...], ...] = ()
    sources: tuple[str | None, ...] = ()
    extras: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)

    @property
    def batch_size(self) -> int:
        return self.images.shape[0]

    @property
    def num_views(self) -> int:
        return self.images.shape[1]

    @property
    def disparity(self) -> torch.Tensor | None:
        """``(B, V, 1, H, W)`` GT inverse depth, 0 where unknown."""
        return None if self.depth is None else depth_to_disparity(self.depth)[0]

    def planes(self, num: int, *, endpoint: bool = True, view: int = 0) -> torch.Tensor:
        """``(B, D)`` disparity planes over ``disparity_range[:, view]`` (``planes_from_range``)."""
        if self.disparity_range is None:
            raise ValueError(
                "SceneBatch.planes: the batch has no disparity_range (set a plane protocol)"
            )
        return planes_from_range(self.disparity_range[:, view], num, endpoint=endpoint)

    def to(
        self,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
        non_blocking: bool = False,
    ) -> SceneBatch:
        """Move tensors (and cast floating ones to ``dtype`` when given)."""

        def mv(t: torch.Tensor) -> torch.Tensor:
            dt = dtype if t.is_floating_point() else None
            return t.to(device=device, dtype=dt, non_blocking=non_blocking)

        return map_tensors(self, mv)

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (tensors and metadata)."""
        out = {
            f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "extras"
        }
        out.update(self.extras)
        return out

    def pin_memory(self) -> SceneBatch:
        """For ``DataLoader(pin_memory=True)``."""
        return map_tensors(self, torch.Tensor.pin_memory)


def collate_scenes(scenes: Sequence[Scene]) -> SceneBatch:
    """Stack scenes of equal view count, size and dtype (a ``DataLoader`` ``collate_fn``).

    Raises:
        ValueError: empty input, or scenes that differ in V, H, W or dtype (named by index).

    Example:
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> b = collate_scenes([synthetic_scene(i, views=2, height=16, width=16, natural_textures=0) for i in range(3)])
        >>> tuple(b.images.shape), tuple(b.planes(8).shape)
        ((3, 2, 3, 16, 16), (3, 8))
    """
    if len(scenes) == 0:
        raise ValueError("collate_scenes: no scenes")
    first = scenes[0]
    shape = tuple(first.images.shape)
    for i, s in enumerate(scenes):
        if tuple(s.images.shape) != shape or s.images.dtype != first.images.dtype:
            raise ValueError(
                f"collate_scenes: scene {i} has images {tuple(s.images.shape)} {s.images.dtype}, scene 0 "
                f"{shape} {first.images.dtype}; resize / crop to one size and view count first"
            )

    def stack(values: list[torch.Tensor | None]) -> torch.Tensor | None:
        return None if any(v is None for v in values) else torch.stack(values)

    extras = {}
    for key, v0 in first.extras.items():
        vals = [s.extras.get(key) for s in scenes]
        if all(v is not None and v.shape == v0.shape and v.dtype == v0.dtype for v in vals):
            extras[key] = torch.stack(vals)
    return SceneBatch(
        *(torch.stack([getattr(s, f) for s in scenes]) for f in ("images", "K", "cam_T_world")),
        depth=stack([s.depth for s in scenes]),
        disparity_range=stack([s.disparity_range for s in scenes]),
        names=tuple(s.names for s in scenes),
        sources=tuple(s.source for s in scenes),
        extras=extras,
    )
