"""The one data pipeline: ``mvsgeom.Scene`` samples -> ``(B, V, ...)`` batches -> network inputs: datasets of
V-view samples (reference first), :func:`open_source` for a ``--data`` spec, :func:`collate` to a :class:`Batch`;
the rules (sources, split seeds, epoch orders, transform randomness): ``docs/data.md``, "Datasets and batching".
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import inspect
import itertools
import math
import re
import shutil
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from atvsnet.nn.config import MULTIPLE
from mvsgeom import disparity_to_depth
from mvsgeom import (
    PLANE_PROTOCOLS,
    Scene,
    SceneBatch,
    check_choice,
    collate_scenes,
    depth_to_disparity,
)
from mvsgeom import SOURCE_RULES, classical_mvs, planes_from_range, select_sources, with_plane_range
from mvsgeom.io import (
    FORMATS,
    detect_format,
    find_scenes,
    read_cameras,
    read_pfm,
    read_scene,
    write_pfm,
)
from mvsgeom.synthetic import TextureBank, standardize_images, synthetic_scene

__all__ = [
    "SPLITS",
    "MULTIPLE",
    "synthetic_seed",
    "sample_generator",
    "SceneDataset",
    "SyntheticDataset",
    "SyntheticStream",
    "PseudoLabelled",
    "pseudo_disparity",
    "open_source",
    "parse_mixture",
    "mixture_choice",
    "Batch",
    "network_inputs",
    "collate",
    "network_size",
    "parse_size",
    "parse_value",
]

SPLITS = ("train", "val", "test")
Transform = Callable[..., Scene]


def synthetic_seed(split: str, index: int) -> int:
    """Seed of synthetic scene ``index`` of ``split``: ``3 index + position of split in SPLITS``.

    Example:
        >>> [synthetic_seed("train", i) for i in range(3)], synthetic_seed("test", 0)
        ([0, 3, 6], 2)
    """
    check_choice("split", split, SPLITS)
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    return len(SPLITS) * int(index) + SPLITS.index(split)


def sample_generator(seed: int | None, index: int) -> torch.Generator:
    """The transform generator of sample ``index``: a pure function of ``(seed, index)``, or (``seed``
    None) a draw from torch's global generator.

    Example:
        >>> a, b = (torch.rand(2, generator=sample_generator(7, 3)) for _ in range(2))
        >>> torch.equal(a, b)
        True
    """
    draw = (
        int(torch.randint(0, 2**62, (1,)))
        if seed is None
        else (int(seed) * 1_000_003 + int(index)) % (2**63)
    )
    return torch.Generator().manual_seed(draw)


class _Cycling:
    """``scene(index)`` for any index: epoch ``index // len`` in a seeded order (or in order);
    ``transform`` applied last with the generator of ``(seed, index)``."""

    seed, shuffle, transform = None, False, None

    def scene(self, index: int) -> Scene:
        n = len(self)
        epoch, pos = divmod(int(index), n)
        if self.shuffle:
            pos = int(np.random.default_rng([self.seed or 0, epoch]).permutation(n)[pos])
        return self[pos]

    def _transformed(self, scene: Scene, index: int) -> Scene:
        return (
            scene
            if self.transform is None
            else self.transform(scene, generator=sample_generator(self.seed, index))
        )


class SceneDataset(_Cycling, Dataset):
    """V-view samples from stored scenes, one per (scene, reference view) with enough sources.

    ``scenes``: paths or ``(path, reader_options)`` pairs; sources by the ``mvsgeom.select_sources``
    rule ``sources``; ``plane_protocol`` sets ``disparity_range``; ``transform(scene, *, generator)`` runs last.

    Example:
        >>> import tempfile
        >>> from mvsgeom.io import write_mvsnet
        >>> write_mvsnet(d := tempfile.mkdtemp(), synthetic_scene(0, views=4, height=32, width=40, natural_textures=0))
        >>> ds = SceneDataset([d], num_views=3)
        >>> len(ds), ds[0].num_views
        (4, 3)
    """

    def __init__(
        self,
        scenes: Sequence[str | Path | tuple[str | Path, Mapping[str, Any]]],
        *,
        num_views: int = 3,
        format: str = "auto",
        sources: str = "pair",
        references: str = "all",
        plane_protocol: str | None = "camera",
        transform: Transform | None = None,
        seed: int | None = None,
        shuffle: bool = False,
        baseline: tuple[float, float] = (0.0, math.inf),
        max_angle: float = 90.0,
        reader_options: Mapping[str, Any] | None = None,
    ) -> None:
        check_choice("sources", sources, SOURCE_RULES)
        check_choice("references", references, ("all", "first"))
        check_choice("plane_protocol", plane_protocol, (*PLANE_PROTOCOLS, None))
        if num_views < 1:
            raise ValueError(f"num_views must be >= 1, got {num_views}")
        self.num_views, self.plane_protocol, self.transform = num_views, plane_protocol, transform
        self.seed, self.shuffle, self.paths, self.reader_options = (
            seed,
            shuffle,
            [],
            dict(reader_options or {}),
        )
        self.samples: list[tuple[Path, str, dict[str, Any], list[str]]] = []
        for entry in scenes:
            path, opts = entry if isinstance(entry, tuple) else (entry, {})
            path, opts = Path(path), {**self.reader_options, **dict(opts)}
            self.paths.append(path)
            fmt = detect_format(path) if format == "auto" else format
            cams = self._cameras(path, fmt, opts)
            for r in range(len(cams.names)) if references == "all" else range(1):
                try:
                    src = select_sources(
                        sources,
                        r,
                        num_views - 1,
                        cam_T_world=cams.cam_T_world,
                        pair_scores=cams.pair_scores,
                        baseline=baseline,
                        max_angle=max_angle,
                    )
                except ValueError as e:
                    raise ValueError(f"{path}: {e}") from None
                if len(src) == num_views - 1:
                    self.samples.append(
                        (path, fmt, opts, [cams.names[r]] + [cams.names[j] for j in src])
                    )

    @staticmethod
    def _cameras(
        path: Path, fmt: str, opts: dict[str, Any]
    ):  # by the camera reader (its options) if any
        if (reader := FORMATS[fmt][2]) is None:
            return read_scene(path, format=fmt, **{**opts, "load_depth": False})
        accepted = inspect.signature(reader).parameters
        return read_cameras(path, format=fmt, **{k: v for k, v in opts.items() if k in accepted})

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, index: int) -> Scene:
        path, fmt, opts, views = self.samples[index]
        if fmt == "demon_h5":
            views = [int(v[1:]) for v in views]  # the h5 reader selects views by index (v0 = 0)
        scene = read_scene(path, format=fmt, views=views, **opts)
        if self.plane_protocol is not None:
            scene = with_plane_range(scene, self.plane_protocol)
        return self._transformed(scene, index)

    def describe(self) -> str:
        return f"{len(self.samples)} reference views from {len(self.paths)} scene(s)"


class SyntheticDataset(_Cycling, Dataset):
    """``size`` synthetic scenes of one split (``size=None``: endless).

    Scene i is ``synthetic_scene(synthetic_seed(split, start + i), **scene_options)``; a seed that fails
    to render is replaced by that of index ``i + RETRY_STRIDE`` (and so on).

    Example:
        >>> ds = SyntheticDataset("test", 10, views=2, height=16, width=16, natural_textures=0)
        >>> len(ds), ds[3].source
        (10, 'synthetic:11')
    """

    RETRY_STRIDE = 1_000_000_007

    def __init__(
        self,
        split: str = "train",
        size: int | None = 1000,
        *,
        start: int = 0,
        transform: Transform | None = None,
        seed: int | None = None,
        **scene_options: Any,
    ) -> None:
        synthetic_seed(split, start)
        if size is not None and size < 0:
            raise ValueError(f"size must be >= 0, got {size}")
        self.split, self.size, self.start = split, None if size is None else int(size), int(start)
        self.transform, self.seed, self._textures = (
            transform,
            seed,
            scene_options.pop("textures", None),
        )
        self.scene_options = scene_options

    def __len__(self) -> int:
        if self.size is None:
            raise TypeError("an endless synthetic dataset has no length")
        return self.size

    def seed_of(self, index: int) -> int:
        """The renderer seed of sample ``index`` (before any retry)."""
        if self.size is not None and not 0 <= index < self.size:
            raise IndexError(f"index {index} out of range for {self.size} scenes")
        return synthetic_seed(self.split, self.start + int(index))

    def __getitem__(self, index: int) -> Scene:
        seed, error = self.seed_of(index), None
        if self._textures is None:
            self._textures = TextureBank()
        for attempt in range(5):  # a degenerate layout: take the seed of index + RETRY_STRIDE
            try:
                scene = synthetic_scene(
                    seed + attempt * len(SPLITS) * self.RETRY_STRIDE,
                    textures=self._textures,
                    **self.scene_options,
                )
                break
            except RuntimeError as e:
                error = e
        else:
            raise RuntimeError(
                f"synthetic sample {index}: 5 seeds in a row failed to render"
            ) from error
        return self._transformed(scene, index)

    def scene(self, index: int) -> Scene:
        return self[index] if self.size is None else super().scene(index)

    def describe(self) -> str:
        return (
            f"synthetic scenes, split {self.split!r} (seeds synthetic_seed({self.split!r}, {self.start} + i)), "
            f"options {self.scene_options or 'default'}"
        )


class SyntheticStream(IterableDataset):
    """Endless synthetic scenes of one split, indices ``start, start + 1, ...`` (worker w of n
    takes ``start + w + k n``).

    Example:
        >>> it = iter(SyntheticStream("train", views=2, height=16, width=16, natural_textures=0))
        >>> [next(it).source for _ in range(2)]
        ['synthetic:0', 'synthetic:3']
    """

    def __init__(
        self,
        split: str = "train",
        *,
        start: int = 0,
        transform: Transform | None = None,
        seed: int | None = None,
        **scene_options: Any,
    ) -> None:
        self.scenes, self.start = (
            SyntheticDataset(split, None, transform=transform, seed=seed, **scene_options),
            int(start),
        )

    def __iter__(self) -> Iterator[Scene]:
        info = get_worker_info()
        worker, step = (0, 1) if info is None else (info.id, info.num_workers)
        yield from map(self.scenes.__getitem__, itertools.count(self.start + worker, step))


def pseudo_disparity(
    sample: Scene, num_planes: int, *, scale: float = 1.0, min_confidence: float = 0.0
) -> torch.Tensor:
    """``(1, 1, h, w)`` pseudo-label of ``sample``'s view 0, the one rule of training's
    :class:`PseudoLabelled` and of adaptation's pseudo-label term: ``mvsgeom.classical_mvs``
    (processing ``scale``) over ``num_planes`` planes of the sample's plane range, with its
    left-right consistency check against view 1; 0 where the check rejects a pixel or the
    confidence is below ``min_confidence`` (no label there).

    Example:
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> s = with_plane_range(synthetic_scene(2, views=2, height=48, width=64), "camera")
        >>> d = pseudo_disparity(s, 16)
        >>> d.shape, bool((d >= 0).all()), bool((pseudo_disparity(s, 16, min_confidence=0.9) <= d).all())
        (torch.Size([1, 1, 48, 64]), True, True)
    """
    planes = planes_from_range(sample.disparity_range[0].double(), num_planes)[0].to(
        sample.images.dtype
    )
    disparity, conf = classical_mvs(
        sample.images, sample.K, sample.cam_T_world, planes, scale=scale, consistency=True
    )
    return torch.where(conf.reshape(disparity.shape) >= min_confidence, disparity, 0)


class PseudoLabelled(_Cycling, Dataset):
    """The samples of ``base`` with the reference's depth replaced by a pseudo-label: the depth of
    ``mvsgeom.classical_mvs`` on the sample itself (its ``protocol`` plane range, ``num_planes``
    planes, processing ``scale``) where its left-right consistency check keeps it and its
    confidence is at least ``min_confidence`` (textureless pixels such as a black backdrop pass the
    consistency check at a random depth; on the templeRing, confidence >= 0.3 kept 40-60 % of the
    consistent pixels and >= 99.9 % of those back-project into the published bounding box), 0 elsewhere (the
    supervised loss ignores those pixels; ``--loss mixed`` adds the self-supervised loss there).
    Labels are computed on first use and cached as ``cache/<scene>-<hash>/<ref>_<sources>.pfm``
    (atomic writes: parallel loaders may race, never corrupt), so each costs its classical run once;
    the other views' depth is 0.

    Example:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from mvsgeom.io import write_mvsnet
        >>> d = Path(tempfile.mkdtemp())
        >>> write_mvsnet(d / "s", synthetic_scene(0, views=3, height=32, width=48, natural_textures=0))
        >>> ds = PseudoLabelled(SceneDataset([d / "s"], num_views=2, plane_protocol=None), d / "cache", num_planes=16)
        >>> s = ds[0]
        >>> float(s.depth[1].abs().sum()), len(list((d / "cache").rglob("*.pfm")))
        (0.0, 1)
    """

    def __init__(
        self,
        base: SceneDataset,
        cache: str | Path,
        *,
        num_planes: int = 64,
        scale: float = 0.5,
        protocol: str = "camera",
        min_confidence: float = 0.3,
    ) -> None:
        check_choice("protocol", protocol, PLANE_PROTOCOLS)
        if not 0 <= min_confidence < 1:
            raise ValueError(
                f"pseudo-labels: min_confidence must be in [0, 1), got {min_confidence}"
            )
        self.min_confidence = float(min_confidence)
        if num_planes < 2 or not 0 < scale <= 1:
            raise ValueError(
                f"pseudo-labels: num_planes must be >= 2 and 0 < scale <= 1, got {num_planes}, {scale}"
            )
        self.base, self.cache, self.num_planes, self.scale, self.protocol = (
            base,
            Path(cache),
            int(num_planes),
            float(scale),
            protocol,
        )
        self.seed, self.shuffle = base.seed, base.shuffle

    def __len__(self) -> int:
        return len(self.base)

    def _file(self, scene: Scene) -> Path:
        where = str(Path(str(scene.source)).resolve())
        setting = f"{where}|{self.num_planes}|{self.scale}|{self.protocol}"
        if self.min_confidence:  # (the cache key of min_confidence 0 is that of the first labels)
            setting += f"|{self.min_confidence}"
        key = hashlib.sha1(setting.encode()).hexdigest()[:10]
        return (
            self.cache
            / f"{Path(where).name}-{key}"
            / f"{scene.names[0]}_{'_'.join(scene.names[1:])}.pfm"
        )

    def __getitem__(self, index: int) -> Scene:
        scene = self.base[index]
        f = self._file(scene)
        if f.is_file():
            depth = torch.from_numpy(read_pfm(f).copy()).to(scene.images.dtype)
        else:
            disparity = pseudo_disparity(
                with_plane_range(scene, self.protocol),
                self.num_planes,
                scale=self.scale,
                min_confidence=self.min_confidence,
            )
            depth = disparity_to_depth(disparity[0, 0])[0]  # 0 where no label
            write_pfm(f, depth.float().numpy())  # atomic
        maps = torch.zeros(scene.num_views, 1, *scene.size, dtype=scene.images.dtype)
        maps[0, 0] = depth
        return scene.replace(depth=maps)

    def describe(self) -> str:
        return f"{self.base.describe()}, pseudo-labels of classical_mvs + consistency (cache {self.cache})"


def parse_mixture(text: str) -> list[tuple[str, float]]:
    """A ``--data`` value -> ``[(spec, weight), ...]``: comma-separated ``SPEC[@WEIGHT]`` (weight
    default 1; ValueError unless finite and > 0; a comma before a number stays in its SPEC, as in
    ``?bounds=-0.02,-0.03,...``). One spec without a weight is a plain source.

    Example:
        >>> parse_mixture("synthetic@1,hololens:D?frames=0:260@3")
        [('synthetic', 1.0), ('hololens:D?frames=0:260', 3.0)]
    """
    out = []
    # a comma before a number belongs to a list of numbers (``?bounds=-0.02,-0.03,...``), not a new source
    for part in (p.strip() for p in re.split(r",(?![-+]?\.?\d)", str(text))):
        spec, at, weight = part.rpartition("@") if "@" in part else (part, "", "1")
        try:
            w = float(weight)
        except ValueError:
            raise ValueError(
                f"--data {part!r}: the weight after '@' must be a number, got {weight!r}"
            ) from None
        if not spec or not (math.isfinite(w) and w > 0):
            raise ValueError(f"--data {part!r}: expected SPEC@WEIGHT with a finite weight > 0")
        out.append((spec, w))
    return out


def mixture_choice(weights: Sequence[float], seed: int, batch: int) -> int:
    """Which source of a mixture feeds batch ``batch``: a draw with probabilities ``weights / sum``,
    a pure function of ``(seed, batch)`` (so a resumed run draws the same sources).

    Example:
        >>> [mixture_choice([1, 3], 0, b) for b in range(8)] == [mixture_choice([1, 3], 0, b) for b in range(8)]
        True
    """
    if len(weights) == 1:
        return 0
    p = np.asarray(weights, dtype=np.float64)
    return int(
        np.random.default_rng([int(seed) % 2**32, int(batch), 7]).choice(len(p), p=p / p.sum())
    )


_WORDS = {
    "true": True,
    "yes": True,
    "on": True,
    "false": False,
    "no": False,
    "off": False,
    "none": None,
    "null": None,
}


def parse_value(text: str) -> Any:
    """A ``KEY=VALUE`` value: ``true/false``, ``none``, ints, floats, comma-separated tuples, else
    the string.

    Example:
        >>> parse_value("2,5"), parse_value("off"), parse_value("0.5"), parse_value("nearest")
        ((2, 5), False, 0.5, 'nearest')
    """
    low = text.strip().lower()
    if low in _WORDS:
        return _WORDS[low]
    if "," in text:
        return tuple(parse_value(t) for t in text.split(",") if t.strip())
    for cast in (int, float):
        with contextlib.suppress(ValueError):
            return cast(text)
    return text.strip()


def _split_query(spec: str) -> tuple[str, dict[str, Any]]:
    """``"FORMAT:PATH?key=value&key2=value2"`` -> ``("FORMAT:PATH", {key: value, ...})`` (values as text)."""
    base, q, query = spec.partition("?")
    options = {}
    for item in filter(None, query.split("&")) if q else ():
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(
                f"--data {spec!r}: reader options after '?' must be key=value, got {item!r}"
            )
        options[key] = parse_value(value)
    return base, options


def photo_scene(folder: str | Path, work: str | Path, *, progress: bool = False) -> Path:
    """The MVSNet scene behind ``--data photos:DIR``: ``DIR/scene`` where DIR is an
    ``atvsnet reconstruct`` output or an ``atvsnet sample`` folder (it has ``scene/pair.txt``);
    else the cameras of the photos in DIR by structure from motion
    (``atvsnet.pipelines.sfm.photo_cameras``; a COLMAP model in ``DIR/sparse[/0]`` with the photos
    in ``DIR/images`` is used instead of SfM), written once under ``work/<name>-<digest>/scene``
    and reused while DIR's files (names, sizes, times) are the same.

    Example:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> (d / "scene").mkdir(); _ = (d / "scene" / "pair.txt").write_text("0\\n")
        >>> photo_scene(d, d / "work") == d / "scene"
        True
    """
    folder = Path(folder)
    if (folder / "scene" / "pair.txt").is_file():
        return folder / "scene"
    if not folder.is_dir():
        raise ValueError(f"--data photos:{folder}: not a folder")
    listing = sorted(
        (str(f.relative_to(folder)), f.stat().st_size, f.stat().st_mtime_ns)
        for f in folder.rglob("*")
        if f.is_file()
    )
    key = hashlib.sha1(repr((str(folder.resolve()), listing)).encode()).hexdigest()[:10]
    scene = Path(work) / f"{folder.name}-{key}" / "scene"
    if (scene / "pair.txt").is_file():  # pair.txt is written last
        return scene
    from atvsnet.pipelines.sfm import photo_cameras, write_photo_scene

    sparse = [folder / "sparse" / "0", folder / "sparse"]
    model = next(
        (m for m in sparse if any((m / f"cameras.{e}").is_file() for e in ("bin", "txt"))), None
    )
    photos = folder / "images" if model is not None else folder
    cams = photo_cameras(photos, scene.parent / "sfm", cameras=model, progress=progress)
    if scene.exists():
        shutil.rmtree(scene)
    write_photo_scene(cams, scene)
    return scene


def open_source(
    spec: str,
    *,
    views: int,
    size: tuple[int, int] | None = None,
    seed: int = 0,
    start: int = 0,
    shuffle: bool = True,
    synthetic_options: dict[str, Any] | None = None,
    read_options: dict[str, Any] | None = None,
    cache: str | Path | None = None,
) -> SceneDataset | SyntheticDataset | PseudoLabelled:
    """The dataset of a ``--data`` spec (sample any index with ``scene(i)``): ``synthetic[:SPLIT]``
    (default train; ``size`` needed, from scene ``start``), ``FORMAT:PATH`` (``mvsgeom.io.FORMATS``
    or ``auto``) or ``PATH`` (a scene or a folder of scenes; ``seed`` / ``shuffle`` for the epoch
    orders); ``?key=value&...`` after the path adds reader options of this source only (e.g.
    ``hololens:DIR?frames=0:260``); ``pseudo:SPEC`` is SPEC with :class:`PseudoLabelled` depth
    (cached under ``cache``, needed then); ``photos:DIR`` is ``pseudo:`` of :func:`photo_scene`
    (photos without depth: structure from motion once, cached under ``cache/photos``). ValueError
    for an unknown format, a missing path or a folder without scenes."""
    if spec.startswith("photos:"):
        if cache is None:
            raise ValueError(
                f"--data {spec}: photos need a cache folder (for SfM and pseudo-labels)"
            )
        folder, q, query = spec[len("photos:") :].partition("?")
        spec = f"pseudo:mvsnet:{photo_scene(folder, Path(cache) / 'photos')}{q}{query}"
    if spec.startswith("pseudo:"):
        if cache is None:
            raise ValueError(f"--data {spec}: pseudo-labels need a cache folder")
        base = open_source(
            spec[len("pseudo:") :],
            views=views,
            size=size,
            seed=seed,
            start=start,
            shuffle=shuffle,
            read_options=read_options,
        )
        if not isinstance(base, SceneDataset):
            raise ValueError(
                f"--data {spec}: pseudo-labels are for stored scenes, not synthetic ones (those have GT)"
            )
        return PseudoLabelled(base, cache)
    if spec == "synthetic" or spec.startswith("synthetic:"):
        split = spec.partition(":")[2] or "train"
        check_choice(f"--data {spec}: the synthetic split", split, SPLITS)
        if size is None:
            raise ValueError("--data synthetic needs an image size")
        return SyntheticDataset(
            split,
            None,
            start=start,
            views=views,
            height=size[0],
            width=size[1],
            **dict(synthetic_options or {}),
        )
    spec, query = _split_query(spec)
    fmt, _, path = spec.partition(":")
    if not path or len(fmt) == 1:  # no prefix (or a Windows drive letter)
        fmt, path = "auto", spec
    try:
        paths = find_scenes(path, format=fmt)
    except ValueError as e:
        raise ValueError(f"--data: {e}") from None
    return SceneDataset(
        paths,
        num_views=views,
        format=fmt,
        sources="nearest",
        plane_protocol=None,
        seed=seed,
        shuffle=shuffle,
        reader_options={**dict(read_options or {}), **query},
    )


@dataclasses.dataclass
class Batch:
    """Network inputs and targets of B samples (view 0 the reference): :func:`network_inputs`.

    ``images (B, V, 3, H, W)`` standardised, ``K (B, V, 3, 3)``, ``cam_T_world (B, V, 4, 4)``,
    ``planes (B, D)``, the reference's ``depth (B, 1, H, W)`` (0 = unknown) or None, ``sources``,
    ``rgb`` the images before standardisation (in [0, 1]; a photometric loss compares them) or None.
    """

    images: torch.Tensor
    K: torch.Tensor
    cam_T_world: torch.Tensor
    planes: torch.Tensor
    depth: torch.Tensor | None
    sources: list[str]
    rgb: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> Batch:
        """Every tensor moved to ``device`` (non-blocking where possible)."""
        return dataclasses.replace(
            self,
            **{
                k: v.to(device, non_blocking=True)
                for k, v in vars(self).items()
                if isinstance(v, torch.Tensor)
            },
        )

    @property
    def disparity(self) -> torch.Tensor | None:
        """``(B, 1, H, W)`` ground-truth disparity, 0 where the depth is unknown."""
        return None if self.depth is None else depth_to_disparity(self.depth)[0]


def network_inputs(batch: SceneBatch, num_planes: int) -> Batch:
    """What the network takes from a :class:`~mvsgeom.SceneBatch`: images standardised per
    image, ``num_planes`` planes uniform in disparity over the reference's ``disparity_range``
    (computed in float64; ValueError without one), the reference depth."""
    if batch.disparity_range is None:
        raise ValueError("collate: a scene has no disparity_range (pick a plane protocol)")
    rgb = batch.images.float()
    planes = planes_from_range(batch.disparity_range[:, 0].double(), num_planes).float()  # (B, D)
    depth = None if batch.depth is None else batch.depth[:, 0].float()
    return Batch(
        standardize_images(rgb),
        batch.K.float(),
        batch.cam_T_world.float(),
        planes,
        depth,
        [str(s) for s in batch.sources],
        rgb,
    )


def collate(scenes: Sequence[Scene], num_planes: int) -> Batch:
    """``mvsgeom.collate_scenes`` (equal sizes and view counts) then :func:`network_inputs`."""
    return network_inputs(collate_scenes(scenes), num_planes)


def parse_size(text: str | None, *, flag: str = "size") -> tuple[int, int] | None:
    """``"64x96"`` -> ``(64, 96)`` (H x W; ValueError naming ``flag`` unless positive integers); None -> None.

    Example:
        >>> parse_size("64x96")
        (64, 96)
    """
    if text is None:
        return None
    try:
        h, w = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"{flag} must be HxW (e.g. 64x96), got {text!r}") from None
    if h < 1 or w < 1:
        raise ValueError(f"{flag} must be positive, got {text!r}")
    return h, w


def network_size(
    size: tuple[int, int], requested: tuple[int, int] | None = None, *, max_side: int | None = None
) -> tuple[int, int]:
    """The network's input size for an image of ``size = (H, W)``: ``requested`` (ValueError unless
    positive multiples of 32), else each side rounded to a multiple of 32 (at least 32) after
    scaling the longer side down to ``max_side``.

    Example:
        >>> network_size((480, 640)), network_size((480, 640), max_side=320)
        ((480, 640), (256, 320))
    """
    if requested is not None:
        h, w = requested
        if h < MULTIPLE or w < MULTIPLE or h % MULTIPLE or w % MULTIPLE:
            raise ValueError(
                f"size: both sides must be positive multiples of {MULTIPLE}, got {h}x{w}"
            )
        return int(h), int(w)
    H, W = size
    s = 1.0 if max_side is None else min(1.0, max_side / max(H, W))
    return tuple(max(MULTIPLE, int(round(x * s / MULTIPLE)) * MULTIPLE) for x in (H, W))  # type: ignore[return-value]
