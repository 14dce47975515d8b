"""Datasets of V-view samples (torch ``Dataset`` / ``IterableDataset``), all yielding Scenes.

* :class:`SceneDataset`: stored scenes (any format ``read_scene`` reads). One sample per
  (scene, reference view); sources by ``pair.txt`` scores (``sources="pair"``), by baseline
  (``"baseline"``) or in file order (``"order"``); planes by a named protocol
  (``atvsnet.data.planes``); then an optional transform (resize / crop / augmentation).
* :class:`SyntheticDataset`: a fixed number of synthetic scenes, scene i of split s rendered
  from seed ``3 i + {train: 0, val: 1, test: 2}[s]``: the splits never share a seed.
* :class:`SyntheticStream`: the same seeds without end (an ``IterableDataset``), split across
  ``DataLoader`` workers.

Use ``collate_scenes`` as the ``DataLoader``'s ``collate_fn``. Randomness of transforms: with
``seed=None`` each sample draws a seed from torch's global generator (which ``DataLoader``
seeds per worker and epoch); with an integer ``seed`` sample i always gets the same
augmentation.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from .formats import FORMATS, detect_format, read_cameras, read_scene
from .planes import PLANE_PROTOCOLS, with_plane_range
from .scene import Scene
from .synthetic import synthetic_scene
from .textures import TextureBank
from .views import select_by_baseline, select_by_scores

__all__ = ["SceneDataset", "SyntheticDataset", "SyntheticStream", "SPLITS", "synthetic_seed"]

SPLITS = ("train", "val", "test")
Transform = Callable[..., Scene]


def synthetic_seed(split: str, index: int) -> int:
    """Seed of synthetic scene ``index`` of ``split``: ``3 index + position of split in SPLITS``.

    Example:
        >>> [synthetic_seed("train", i) for i in range(3)], synthetic_seed("test", 0)
        ([0, 3, 6], 2)
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    return len(SPLITS) * int(index) + SPLITS.index(split)


def _generator(seed: int | None, index: int) -> torch.Generator:
    g = torch.Generator()
    if seed is None:
        g.manual_seed(int(torch.randint(0, 2**62, (1,))))
    else:
        g.manual_seed((int(seed) * 1_000_003 + int(index)) % (2**63))
    return g


class SceneDataset(Dataset):
    """V-view samples from stored scenes.

    Args:
        scenes: scene paths, or ``(path, reader_options)`` pairs (e.g.
            ``("test.h5", {"sequence": "seq_1"})``).
        num_views: V (reference + V - 1 sources).
        format: reader format name or ``"auto"``.
        sources: ``"pair"`` (``pair.txt`` / neighbour scores, best first), ``"baseline"``
            (nearest cameras with a baseline in ``baseline`` and an axis angle below
            ``max_angle``) or ``"order"`` (the next views in file order).
        references: ``"all"`` (every view with enough sources is a reference) or ``"first"``.
        plane_protocol: one of ``PLANE_PROTOCOLS`` (sets ``disparity_range``), or None.
        transform: ``(scene, *, generator) -> Scene`` applied last (e.g. ``Compose``).
        seed: fixes the transforms' randomness per sample (default: torch's global RNG).
        baseline: ``(min, max)`` baseline for ``sources="baseline"``.
        max_angle: degrees, for ``sources="baseline"``.
        reader_options: passed to every ``read_scene`` call (e.g. ``dtype``, ``intrinsics_scale``).

    Example:
        >>> import tempfile
        >>> from atvsnet.data import synthetic_scene, write_mvsnet
        >>> d = tempfile.mkdtemp()
        >>> write_mvsnet(d, synthetic_scene(0, views=4, height=32, width=40, natural_textures=0))
        >>> ds = SceneDataset([d], num_views=3)
        >>> len(ds), ds[0].num_views
        (4, 3)
    """

    def __init__(self, scenes: Sequence[str | Path | tuple[str | Path, Mapping[str, Any]]], *, num_views: int = 3,
                 format: str = "auto", sources: str = "pair", references: str = "all",
                 plane_protocol: str | None = "camera", transform: Transform | None = None, seed: int | None = None,
                 baseline: tuple[float, float] = (0.0, math.inf), max_angle: float = 90.0,
                 reader_options: Mapping[str, Any] | None = None) -> None:
        if sources not in ("pair", "baseline", "order"):
            raise ValueError(f"sources must be 'pair', 'baseline' or 'order', got {sources!r}")
        if references not in ("all", "first"):
            raise ValueError(f"references must be 'all' or 'first', got {references!r}")
        if plane_protocol is not None and plane_protocol not in PLANE_PROTOCOLS:
            raise ValueError(f"plane_protocol must be one of {PLANE_PROTOCOLS} or None, got {plane_protocol!r}")
        if num_views < 1:
            raise ValueError(f"num_views must be >= 1, got {num_views}")
        self.num_views = num_views
        self.plane_protocol = plane_protocol
        self.transform = transform
        self.seed = seed
        self.reader_options = dict(reader_options or {})
        self.samples: list[tuple[Path, str, dict[str, Any], list[str]]] = []
        for entry in scenes:
            path, opts = (entry if isinstance(entry, tuple) else (entry, {}))
            path = Path(path)
            fmt = detect_format(path) if format == "auto" else format
            opts = {**self.reader_options, **dict(opts)}
            names, pair_scores, cam_T_world = self._index(path, fmt, opts)
            refs = range(len(names)) if references == "all" else range(1)
            for r in refs:
                if sources == "pair":
                    if pair_scores is None:
                        raise ValueError(f"{path}: sources='pair' but the scene has no pair scores "
                                         "(use sources='baseline' or 'order')")
                    src = select_by_scores(pair_scores, r, num_views - 1)
                elif sources == "baseline":
                    src = select_by_baseline(cam_T_world, r, num_views - 1, min_baseline=baseline[0],
                                             max_baseline=baseline[1], max_angle=max_angle)
                else:
                    src = [j for j in range(r + 1, len(names))][: num_views - 1]
                if len(src) == num_views - 1:
                    self.samples.append((path, fmt, opts, [names[r]] + [names[j] for j in src]))

    @staticmethod
    def _index(path: Path, fmt: str, opts: dict[str, Any]):
        cameras_reader = FORMATS[fmt][2]
        if cameras_reader is not None:
            accepted = inspect.signature(cameras_reader).parameters
            cams = read_cameras(path, format=fmt, **{k: v for k, v in opts.items() if k in accepted})
            return list(cams.names), cams.pair_scores, cams.cam_T_world
        scene = read_scene(path, format=fmt, **opts)
        return list(scene.names), scene.pair_scores, scene.cam_T_world

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> Scene:
        path, fmt, opts, views = self.samples[index]
        if fmt == "demon_h5":
            names = [int(v[1:]) for v in views]
            scene = read_scene(path, format=fmt, views=names, **opts)
        else:
            scene = read_scene(path, format=fmt, views=views, **opts)
        if self.plane_protocol is not None:
            scene = with_plane_range(scene, self.plane_protocol)
        if self.transform is not None:
            scene = self.transform(scene, generator=_generator(self.seed, index))
        return scene


class SyntheticDataset(Dataset):
    """``size`` synthetic scenes of one split (seeds ``synthetic_seed(split, start + i)``).

    Args:
        split: ``"train"``, ``"val"`` or ``"test"``; splits never share seeds.
        size: number of scenes.
        start: first scene index within the split.
        transform: optional scene transform (e.g. ``PhotometricAugment``).
        seed: fixes the transform's randomness per sample (default global RNG).
        **scene_options: passed to :func:`synthetic_scene` (``views``, ``height``, ``width``,
            ``noise``, ...).

    Example:
        >>> ds = SyntheticDataset("test", 10, views=2, height=16, width=16, natural_textures=0)
        >>> len(ds), ds[3].source
        (10, 'synthetic:11')
    """

    def __init__(self, split: str = "train", size: int = 1000, *, start: int = 0, transform: Transform | None = None,
                 seed: int | None = None, **scene_options: Any) -> None:
        synthetic_seed(split, start)
        if size < 0:
            raise ValueError(f"size must be >= 0, got {size}")
        self.split, self.size, self.start = split, int(size), int(start)
        self.transform, self.seed = transform, seed
        self.scene_options = scene_options
        self._textures = scene_options.pop("textures", None) or TextureBank()

    def __len__(self) -> int:
        return self.size

    def seed_of(self, index: int) -> int:
        """The renderer seed of sample ``index``."""
        if not 0 <= index < self.size:
            raise IndexError(f"index {index} out of range for {self.size} scenes")
        return synthetic_seed(self.split, self.start + index)

    def __getitem__(self, index: int) -> Scene:
        scene = synthetic_scene(self.seed_of(index), textures=self._textures, **self.scene_options)
        if self.transform is not None:
            scene = self.transform(scene, generator=_generator(self.seed, index))
        return scene


class SyntheticStream(IterableDataset):
    """Endless synthetic scenes of one split, scene indices ``start, start + 1, ...``.

    With ``DataLoader(num_workers=n)`` worker w renders indices ``start + w, start + w + n, ...``
    so no scene repeats. ``transform`` / ``seed`` as for :class:`SyntheticDataset`.

    Example:
        >>> it = iter(SyntheticStream("train", views=2, height=16, width=16, natural_textures=0))
        >>> [next(it).source for _ in range(2)]
        ['synthetic:0', 'synthetic:3']
    """

    def __init__(self, split: str = "train", *, start: int = 0, transform: Transform | None = None,
                 seed: int | None = None, **scene_options: Any) -> None:
        synthetic_seed(split, start)
        self.split, self.start = split, int(start)
        self.transform, self.seed = transform, seed
        self.scene_options = scene_options
        self._textures = scene_options.pop("textures", None) or TextureBank()

    def __iter__(self) -> Iterator[Scene]:
        info = get_worker_info()
        worker, step = (0, 1) if info is None else (info.id, info.num_workers)
        i = self.start + worker
        while True:
            scene = synthetic_scene(synthetic_seed(self.split, i), textures=self._textures, **self.scene_options)
            if self.transform is not None:
                scene = self.transform(scene, generator=_generator(self.seed, i))
            yield scene
            i += step
