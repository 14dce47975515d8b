"""Data specs (``--data SPEC``) -> indexable sources of samples (a reference view and its sources).

| spec | samples |
|---|---|
| ``synthetic`` / ``synthetic:train`` | ``atvsnet.data.synthetic_scene`` of the train split's seeds (``atvsnet.data.synthetic_seed``), endless |
| ``synthetic:val``, ``synthetic:test`` | the same from the val / test split's seeds, never trained on |
| ``FORMAT:PATH`` | scenes read with ``read_scene(format=FORMAT)``; FORMAT is one of ``atvsnet.data.formats.FORMATS`` (``mvsnet``, ``colmap``, ``deepmvs``, ``demon_pairs``, ``release``, ``demon_h5``) or ``auto`` |
| ``PATH`` | the same with the format detected |

A PATH is one scene folder, or a folder whose sub-folders are scenes (each detected). Every view
of a folder scene is a reference once; its sources are the ``V - 1`` best by ``pair.txt``
scores, or the nearest views by index when the scene has no scores.

A source maps a sample index to a :class:`~atvsnet.data.scene.Scene` with V views, the reference
first. Finite sources cycle over epochs, each epoch in its own seeded order, so the sample of
any index (and so any training step) is known without replaying the ones before it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from atvsnet.data.scene import Scene

__all__ = ["SyntheticSource", "FolderSource", "open_source", "choose_sources"]


@dataclasses.dataclass
class SyntheticSource:
    """Endless synthetic scenes of one split: index i is
    ``synthetic_scene(synthetic_seed(split, start + i), views=V, height=H, width=W, **options)``.

    The splits (``atvsnet.data.SPLITS``) never share a seed. A seed whose scene fails to render
    is replaced, deterministically, by the scene of index ``i + RETRY_STRIDE`` (and so on).

    Args:
        views: V.
        size: ``(H, W)``, rendered directly at that size.
        split: ``"train"``, ``"val"`` or ``"test"``.
        start: first scene index within the split.
        options: more ``synthetic_scene`` keyword arguments (``natural_textures``, ...).
    """

    views: int
    size: tuple[int, int]
    split: str = "train"
    start: int = 0
    options: dict[str, Any] = dataclasses.field(default_factory=dict)

    RETRY_STRIDE = 1_000_000_007

    def __len__(self) -> int:
        raise TypeError("a synthetic source is endless")

    def seed_of(self, index: int) -> int:
        """The renderer seed of index ``index`` (before any retry)."""
        from atvsnet.data import synthetic_seed

        return synthetic_seed(self.split, self.start + int(index))

    def scene(self, index: int) -> Scene:
        from atvsnet.data import synthetic_scene

        if not hasattr(self, "_textures"):
            from atvsnet.data import TextureBank

            self._textures = TextureBank()
        error = None
        for attempt in range(5):
            seed = self.seed_of(int(index) + attempt * self.RETRY_STRIDE)
            try:
                return synthetic_scene(seed, views=self.views, height=self.size[0], width=self.size[1],
                                       textures=self._textures, **self.options)
            except RuntimeError as e:  # a degenerate layout: take the next deterministic seed
                error = e
        raise RuntimeError(f"synthetic sample {index}: 5 seeds in a row failed to render") from error

    def describe(self) -> str:
        return (f"synthetic scenes, split {self.split!r} (seeds synthetic_seed({self.split!r}, {self.start} + i)), "
                f"options {self.options or 'default'}")


def choose_sources(num_views: int, ref: int, count: int, scores: torch.Tensor | None) -> list[int]:
    """Indices of ``count`` source views for reference ``ref``: best ``pair.txt`` scores first,
    then (if the scores list too few) the nearest views by index.

    Raises:
        ValueError: the scene has fewer than ``count + 1`` views.

    Example:
        >>> choose_sources(5, 2, 2, None)
        [1, 3]
        >>> choose_sources(3, 0, 1, torch.tensor([[0, 0.2, 0.9], [0, 0, 0], [0, 0, 0]]))
        [2]
    """
    if num_views < count + 1:
        raise ValueError(f"--views {count + 1}: the scene has only {num_views} views")
    chosen: list[int] = []
    if scores is not None:
        from atvsnet.data.views import select_by_scores

        chosen = select_by_scores(scores, ref, count)
    rest = sorted((j for j in range(num_views) if j != ref and j not in chosen), key=lambda j: (abs(j - ref), j))
    return chosen + rest[: count - len(chosen)]


@dataclasses.dataclass
class FolderSource:
    """Samples (scene folder, reference, sources) from stored scenes.

    Args:
        paths: scene folders (or files).
        views: V.
        format: reader format name or ``"auto"``.
        seed: the epoch orders' seed.
        shuffle: draw each epoch in a seeded random order (training) or in order (evaluation).
        read_options: passed to ``read_scene``.
    """

    paths: list[Path]
    views: int
    format: str = "auto"
    seed: int = 0
    shuffle: bool = True
    read_options: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        from atvsnet.data.formats import read_cameras

        self.samples: list[tuple[Path, list[str]]] = []
        for p in self.paths:
            try:
                cams = read_cameras(p, format=self.format)
                names, scores = list(cams.names), cams.pair_scores
            except ValueError:  # formats without a camera-only reader
                from atvsnet.data.formats import read_scene

                s = read_scene(p, format=self.format, load_depth=False)
                names, scores = list(s.names), s.pair_scores
            for ref in range(len(names)):
                src = choose_sources(len(names), ref, self.views - 1, scores)
                self.samples.append((p, [names[ref]] + [names[j] for j in src]))
        if not self.samples:
            raise ValueError(f"no samples in {[str(p) for p in self.paths]}")

    def __len__(self) -> int:
        return len(self.samples)

    def item(self, index: int) -> int:
        """The sample (position in ``samples``) that index ``index`` draws."""
        n = len(self.samples)
        epoch, pos = divmod(int(index), n)
        if not self.shuffle:
            return pos
        return int(np.random.default_rng([self.seed, epoch]).permutation(n)[pos])

    def scene(self, index: int) -> Scene:
        from atvsnet.data.formats import read_scene

        path, views = self.samples[self.item(index)]
        if self.format == "demon_h5" or (self.format == "auto" and str(path).endswith(".h5")):
            views = [int(v[1:]) for v in views]  # the h5 reader selects views by index (v0 = 0)
        return read_scene(path, format=self.format, views=views, **self.read_options)

    def describe(self) -> str:
        return f"{len(self.samples)} reference views from {len(self.paths)} scene(s) ({self.format})"


def _scene_paths(root: Path, format: str) -> list[Path]:
    from atvsnet.data.formats import FORMATS, detect_format

    if not root.exists():
        raise ValueError(f"--data: {root} does not exist")
    if format != "auto" and format not in FORMATS:
        raise ValueError(f"--data: unknown format {format!r}; known: {sorted(FORMATS)}, auto, synthetic")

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
        raise ValueError(f"--data: {root} is no {format if format != 'auto' else ''} scene and holds none")
    return subs


def open_source(spec: str, *, views: int, size: tuple[int, int] | None = None, seed: int = 0,
                start: int = 0, shuffle: bool = True, synthetic_options: dict[str, Any] | None = None,
                read_options: dict[str, Any] | None = None):
    """A source from a ``--data`` spec (see the module docstring).

    Args:
        spec: ``synthetic[:SPLIT]``, ``FORMAT:PATH`` or ``PATH``.
        views: V per sample.
        size: ``(H, W)`` for synthetic scenes (required for them).
        seed: folders: the epoch order seed.
        start: synthetic: the first scene index in the split.
        shuffle: folders: seeded random epoch order.

    Raises:
        ValueError: an unknown format, a missing path, or a folder without scenes.
    """
    if spec == "synthetic" or spec.startswith("synthetic:"):
        from atvsnet.data import SPLITS

        split = spec.partition(":")[2] or "train"
        if split not in SPLITS:
            raise ValueError(f"--data {spec}: the synthetic split must be one of {SPLITS}")
        if size is None:
            raise ValueError("--data synthetic needs an image size")
        return SyntheticSource(views, size, split, start, dict(synthetic_options or {}))
    fmt, _, path = spec.partition(":")
    if not path or len(fmt) == 1:  # no prefix (or a Windows drive letter)
        fmt, path = "auto", spec
    return FolderSource(_scene_paths(Path(path), fmt), views, fmt, seed, shuffle, dict(read_options or {}))
