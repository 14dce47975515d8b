"""ATVSNetConfig: every size and switch of the network, in one frozen dataclass.

``ATVSNetConfig.paper()`` gives the paper's network (widths of the authors' release),
``ATVSNetConfig.tiny()`` a narrow one for tests, ``ATVSNetConfig.small()`` one in between (about the
geometric mean of the two in parameters), and ``ATVSNetConfig.ablations()`` the variants of
the paper's Tables 3 and 4, each one ``dataclasses.replace`` away from the base config.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from atvsnet._blocks import NORMS
from mvsgeom import check_choice

AGGREGATIONS = ("aam", "attsets", "mean")
AGGREGATION_POINTS = ("aam1", "aam2")
REFINE_INPUTS = ("V_p", "e_p", "V_g", "e_g", "H")
SAMPLE_AT = ("estimate", "plane")
HULL_INVALID = ("ignore", "carve")


@dataclass(frozen=True)
class ATVSNetConfig:
    """Sizes and switches of A-TVSNet. Defaults are the paper's network.

    Attributes:
        feature_channels: FEM output channels F (32); the cost volume has 2F.
        fem_width: FEM base width w; stages are w, 2w, 4w, 4w wide, SPP branches w, fusion 4w.
        fem_units: residual units per FEM stage (3, 8, 3, 3).
        spp_pools: SPP average-pool sizes at 1/4 resolution (64, 32, 16, 8); a pool larger
            than half the feature map is clamped to half of it.
        low_level_channels: channels of the low-level features F^l (16).
        low_level_units: residual units of the low-level net (3).
        crm_channels: CRM base width b (8): encoder 2b, 4b, 8b; filtered volume b channels.
        refine_channels: refinement base width (8): each stem outputs this many channels,
            the U-Net encoder 2x, 4x, 8x; its residual has ``crm_channels`` channels.
        num_planes: D, the number of disparity planes data pipelines should build (128). The
            model has no D-sized weight: any D divisible by 8 runs.
        norm: "batch", "instance" or "group" (see ``atvsnet._blocks``: "batch" uses batch
            statistics at test time too, like the release).
        norm_groups: groups of "group" norm (``gcd(norm_groups, channels)`` are used).
        aggregation: "aam" (paper), "attsets" or "mean": the module at each aggregation point.
        aggregation_points: where it sits: "aam1" after the CRM, "aam2" before the last head.
            Without "aam1" every pair refines its own CRM volume; without "aam2" the refined
            volumes are mean-pooled.
        refine: run the refinement module (paper Table 3, "without refinement" if False).
        refine_inputs: refinement inputs from "V_p", "e_p" (photometric stem, with F^l_ref),
            "V_g", "e_g" (geometric stem, with d_ref) and "H" (hull stem); the logits stem is
            always there.
        sample_at: ``mvsgeom.geometric_cost_volume`` sampling: "estimate" (paper Eq. 2) or
            "plane" (the release).
        hull_invalid: ``mvsgeom.visual_hull`` treatment of views that do not see a voxel:
            "ignore" (paper) or "carve" (the release).
        hull_temperature: None for the step of Eq. 7, or a sigmoid temperature.
        sweep_chunk: planes warped at once by ``mvsgeom.plane_sweep`` (None: all); memory
            only, results are the same.

    Example:
        >>> import dataclasses
        >>> cfg = dataclasses.replace(ATVSNetConfig.tiny(), aggregation="mean")
        >>> cfg.aggregation, cfg.crm_channels
        ('mean', 4)
    """

    feature_channels: int = 32
    fem_width: int = 32
    fem_units: tuple[int, int, int, int] = (3, 8, 3, 3)
    spp_pools: tuple[int, ...] = (64, 32, 16, 8)
    low_level_channels: int = 16
    low_level_units: int = 3
    crm_channels: int = 8
    refine_channels: int = 8
    num_planes: int = 128
    norm: str = "batch"
    norm_groups: int = 8
    aggregation: str = "aam"
    aggregation_points: tuple[str, ...] = ("aam1", "aam2")
    refine: bool = True
    refine_inputs: tuple[str, ...] = REFINE_INPUTS
    sample_at: str = "estimate"
    hull_invalid: str = "ignore"
    hull_temperature: float | None = None
    sweep_chunk: int | None = None

    def __post_init__(self):
        for name in (
            "feature_channels",
            "fem_width",
            "low_level_channels",
            "low_level_units",
            "crm_channels",
            "refine_channels",
            "norm_groups",
        ):
            _check_positive_int(name, getattr(self, name))
        if self.num_planes <= 0 or self.num_planes % 8:
            raise ValueError(f"num_planes must be a positive multiple of 8, got {self.num_planes}")
        if len(self.fem_units) != 4 or any(not isinstance(u, int) or u < 1 for u in self.fem_units):
            raise ValueError(f"fem_units must be 4 positive ints, got {self.fem_units!r}")
        if not self.spp_pools or any(not isinstance(p, int) or p < 1 for p in self.spp_pools):
            raise ValueError(f"spp_pools must be a non-empty tuple of positive ints, got {self.spp_pools!r}")
        check_choice("norm", self.norm, NORMS)
        check_choice("aggregation", self.aggregation, AGGREGATIONS)
        _check_subset("aggregation_points", self.aggregation_points, AGGREGATION_POINTS)
        _check_subset("refine_inputs", self.refine_inputs, REFINE_INPUTS)
        check_choice("sample_at", self.sample_at, SAMPLE_AT)
        check_choice("hull_invalid", self.hull_invalid, HULL_INVALID)
        if self.hull_temperature is not None and not self.hull_temperature > 0:
            raise ValueError(f"hull_temperature must be None or > 0, got {self.hull_temperature!r}")
        if self.sweep_chunk is not None:
            _check_positive_int("sweep_chunk", self.sweep_chunk)
        if not isinstance(self.refine, bool):
            raise ValueError(f"refine must be a bool, got {self.refine!r}")

    # Derived switches --------------------------------------------------------------------

    @property
    def uses_photometric(self) -> bool:
        """The photometric stem (and so the low-level features) is built."""
        return self.refine and bool({"V_p", "e_p"} & set(self.refine_inputs))

    @property
    def uses_geometric(self) -> bool:
        """The geometric stem (and so the source -> reference CRM run) is built."""
        return self.refine and bool({"V_g", "e_g"} & set(self.refine_inputs))

    @property
    def uses_hull(self) -> bool:
        """The visual-hull stem is built."""
        return self.refine and "H" in self.refine_inputs

    @property
    def needs_source_disparity(self) -> bool:
        """Each pair is also run source -> reference (for V_g, e_g or H)."""
        return self.uses_geometric or self.uses_hull

    # Constructors ------------------------------------------------------------------------

    @classmethod
    def paper(cls) -> ATVSNetConfig:
        """The paper's network: FEM 32, F^l 16, CRM 8, refinement 8, D = 128, AAM1 + AAM2."""
        return cls()

    @classmethod
    def tiny(cls) -> ATVSNetConfig:
        """A narrow network for tests: a 3-view 64x96, D = 32 step takes seconds on a CPU."""
        return cls(
            feature_channels=8,
            fem_width=4,
            fem_units=(1, 1, 1, 1),
            spp_pools=(8, 4),
            low_level_channels=4,
            low_level_units=1,
            crm_channels=4,
            refine_channels=4,
            num_planes=32,
            norm_groups=4,
        )

    @classmethod
    def small(cls) -> ATVSNetConfig:
        """Between tiny and paper: 1.03M parameters (tiny 0.32M, paper 3.27M), D = 64.

        FEM F = 16, width 16 (stages 16, 32, 64, 64) with (2, 3, 2, 2) units and SPP pools
        (32, 16, 8); F^l 8 with 2 units; CRM 6 (encoder 12, 24, 48); refinement 6.

        Example:
            >>> cfg = ATVSNetConfig.small()
            >>> ATVSNetConfig.tiny().fem_width < cfg.fem_width < ATVSNetConfig.paper().fem_width
            True
        """
        return cls(
            feature_channels=16,
            fem_width=16,
            fem_units=(2, 3, 2, 2),
            spp_pools=(32, 16, 8),
            low_level_channels=8,
            low_level_units=2,
            crm_channels=6,
            refine_channels=6,
            num_planes=64,
        )

    def ablations(self) -> dict[str, ATVSNetConfig]:
        """The variants of paper Tables 3 (refinement) and 4 (aggregation), built on ``self``.

        Example:
            >>> sorted(ATVSNetConfig.tiny().ablations())[:3]
            ['aam2', 'aam2+aam1', 'attsets']
        """
        def replace(**changes) -> ATVSNetConfig:
            return dataclasses.replace(self, **changes)

        return {
            # Table 3 (two views)
            "no refinement": replace(refine=False),
            "refine w/o V_g, e_g, H": replace(refine_inputs=("V_p", "e_p")),
            "refine w/o H": replace(refine_inputs=("V_p", "e_p", "V_g", "e_g")),
            "full refinement": replace(refine_inputs=REFINE_INPUTS),
            # Table 4 (multi-view): one aggregation at AAM2, then AAM2 + AAM1
            "mean": replace(aggregation="mean", aggregation_points=("aam2",)),
            "attsets": replace(aggregation="attsets", aggregation_points=("aam2",)),
            "aam2": replace(aggregation="aam", aggregation_points=("aam2",)),
            "aam2+aam1": replace(aggregation="aam", aggregation_points=("aam1", "aam2")),
        }


def _check_positive_int(name: str, value: object) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


def _check_subset(name: str, value: object, choices: tuple[str, ...]) -> None:
    if not isinstance(value, tuple):
        raise ValueError(f"{name} must be a tuple drawn from {choices}, got {value!r}")
    unknown = [v for v in value if v not in choices]
    if unknown:
        raise ValueError(f"{name} must be drawn from {choices}, got unknown {unknown!r}")
    if len(set(value)) != len(value):
        raise ValueError(f"{name} has duplicates: {value!r}")
