"""Names that say what they hold, one class per concept, and no dead code (issue 21)."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

import mvsgeom

ROOT = Path(mvsgeom.__file__).parents[1]


def _classes(name: str) -> list[str]:
    where = []
    for package in ("mvsgeom", "atvsnet"):
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text())
            where += [
                f"{path.relative_to(ROOT)}:{n.lineno}"
                for n in ast.walk(tree)
                if isinstance(n, ast.ClassDef) and n.name == name
            ]
    return where


def test_one_scene_class_in_the_libraries():
    assert [where.split(":")[0] for where in _classes("Scene")] == ["mvsgeom/core/scene.py"]
    mt = pytest.importorskip("mvsgeom.testing")
    assert not hasattr(mt, "Scene") and mt.PlanarScene.__name__ == "PlanarScene"


def test_view_selection_is_one_module():
    assert importlib.util.find_spec("mvsgeom.core.views") is None
    from mvsgeom.core import viewselect

    for name in (
        "select_by_scores",
        "select_by_baseline",
        "select_nearest",
        "select_sources",
        "SOURCE_RULES",
    ):
        assert getattr(mvsgeom, name) is getattr(viewselect, name)
        assert name in viewselect.__all__


@pytest.mark.parametrize(
    "module, name",
    [
        ("mvsgeom.io._common", "finite_positive"),
        ("mvsgeom.core.fusion", "_sample_nearest"),
        ("mvsgeom.core.ranges", "_valid_disparity"),  # took depth: now _disparities_of
        ("mvsgeom.testing", "rigs_with_other_source_size"),  # camera_rigs(different_sizes=True)
        ("mvsgeom.testing", "smooth_textures"),
    ],
)
def test_dead_or_misnamed_code_is_gone(module, name):
    pytest.importorskip("hypothesis")
    assert not hasattr(importlib.import_module(module), name)


def test_the_renderer_names_its_range_as_a_range():
    src = (ROOT / "mvsgeom" / "synthetic" / "scenes.py").read_text()
    assert "rng_d " not in src and "rng_d," not in src  # rng_* are the random generators


def test_plane_validity_is_one_predicate():
    import torch

    p = torch.tensor([[0.0, 0.5, -0.1, float("inf"), float("nan")]])
    assert mvsgeom.valid_planes(p).tolist() == [[True, True, False, False, False]]
    spelled = [
        str(path.relative_to(ROOT))
        for path in sorted((ROOT / "mvsgeom" / "core").glob("*.py"))
        if "isfinite(planes) & (planes >= 0)" in path.read_text()
        and path.name not in ("disparity.py", "classical.py", "_costs.py")  # the last two: pending
    ]
    assert spelled == []
