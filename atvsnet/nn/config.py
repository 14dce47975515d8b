"""ATVSNetConfig: every size and switch of the network, in one frozen dataclass, with presets and
the paper's ablations (``docs/model.md``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from atvsnet.nn.blocks import NORMS
from mvsgeom import check_choice

AGGREGATIONS = ("aam", "attsets", "mean")
AGGREGATION_POINTS = ("aam1", "aam2")
REFINE_INPUTS = ("V_p", "e_p", "V_g", "e_g", "H")
SAMPLE_AT = ("estimate", "plane")
HULL_INVALID = ("ignore", "carve")
_POSITIVE = (
    "feature_channels",
    "fem_width",
    "low_level_channels",
    "low_level_units",
    "crm_channels",
    "refine_channels",
    "norm_groups",
)
STRIDE = 4  # feature maps are at 1/4 resolution
MULTIPLE = 32  # H and W: 1/4 resolution, then three stride-2 levels in the 3-D U-Nets


@dataclass(frozen=True)
class ATVSNetConfig:
    """Sizes and switches of A-TVSNet; the defaults are the paper's network. Every field, its
    presets and its meaning are tabled in ``docs/model.md`` ("Configuration").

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
    max_side: int | None = None

    def __post_init__(self):  # what the network can be built from (size bounds: checkpoints')
        for name in _POSITIVE + (() if self.sweep_chunk is None else ("sweep_chunk",)):
            if not _is_int(value := getattr(self, name)) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not _is_int(self.num_planes) or self.num_planes < 8 or self.num_planes % 8:
            raise ValueError(
                f"num_planes must be a positive multiple of 8, got {self.num_planes!r}"
            )
        for name, length in (("fem_units", 4), ("spp_pools", None)):
            value = getattr(self, name)
            if (
                not isinstance(value, tuple)
                or not value
                or len(value) != (length or len(value))
                or not all(_is_int(u) and u >= 1 for u in value)
            ):
                raise ValueError(
                    f"{name} must be a tuple of {length or 'some'} ints >= 1, got {value!r}"
                )
        for name, choices in (
            ("aggregation_points", AGGREGATION_POINTS),
            ("refine_inputs", REFINE_INPUTS),
        ):
            value = getattr(self, name)
            if not isinstance(value, tuple):
                raise ValueError(f"{name} must be a tuple drawn from {choices}, got {value!r}")
            if unknown := [v for v in value if v not in choices]:
                raise ValueError(f"{name} must be drawn from {choices}, got unknown {unknown!r}")
            if len(set(value)) != len(value):
                raise ValueError(f"{name} has duplicates: {value!r}")
        for name, choices in (
            ("norm", NORMS),
            ("aggregation", AGGREGATIONS),
            ("sample_at", SAMPLE_AT),
            ("hull_invalid", HULL_INVALID),
        ):
            check_choice(name, getattr(self, name), choices)
        t = self.hull_temperature
        if t is not None and (
            isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 < t < 1e308
        ):
            raise ValueError(f"hull_temperature must be None or a finite number > 0, got {t!r}")
        if self.max_side is not None and (not _is_int(self.max_side) or self.max_side < 32):
            raise ValueError(f"max_side must be None or an int >= 32, got {self.max_side!r}")
        if not isinstance(self.refine, bool):
            raise ValueError(f"refine must be a bool, got {self.refine!r}")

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

    @classmethod
    def paper(cls) -> ATVSNetConfig:
        """The paper's network: FEM 32, F^l 16, CRM 8, refinement 8, D = 128, AAM1 + AAM2."""
        return cls()

    @classmethod
    def tiny(cls) -> ATVSNetConfig:
        """A narrow network for tests (0.32M parameters): a 3-view 64x96, D = 32 step takes seconds on a CPU."""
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
        """Between tiny and paper: 1.03M parameters (paper 3.27M, about the geometric mean), D = 64.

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
        replace = lambda **changes: dataclasses.replace(self, **changes)  # noqa: E731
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


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
