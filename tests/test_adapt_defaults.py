"""Adaptation's defaults are spelled once: the library functions, ``atvsnet adapt`` /
``predict --adapt`` and ``reconstruct --adapt`` (which calls :func:`adapt_scene` with them) agree."""

import inspect

import pytest

from atvsnet.pipelines import adapt
from atvsnet.pipelines.options import AdaptOptions

# the library keywords that are also AdaptOptions fields of the same name
FIELDS = ("steps", "lr", "pseudo_weight", "adapt_views", "precision", "trainable", "max_seconds")


def _cli_default(field: str):
    return AdaptOptions.__dataclass_fields__[field].default


@pytest.mark.parametrize("function", [adapt.adapt_scene, adapt.adapt_folder])
def test_library_defaults_are_the_command_line_defaults(function):
    params = inspect.signature(function).parameters
    checked = 0
    for keyword in FIELDS:
        if keyword in params:
            assert params[keyword].default == _cli_default(keyword), keyword
            checked += 1
    assert checked >= 5


def test_adapt_scene_samples_pairs_by_default_as_the_command_line_does(monkeypatch):
    """``views=None`` means ``min(V_scene, ADAPT_VIEWS)``, the ``--adapt-views`` default (pairs):
    on a 3-view scene each step asks for one source, not two."""
    from mvsgeom.synthetic import synthetic_scene

    from atvsnet.nn.config import ATVSNetConfig
    from atvsnet.nn.model import ATVSNet

    asked = []
    nearest = adapt.select_nearest

    def spy(num_views, ref, count, *args, **kwargs):
        asked.append(count)
        return nearest(num_views, ref, count, *args, **kwargs)

    monkeypatch.setattr(adapt, "select_nearest", spy)
    scene = synthetic_scene(0, views=3, height=32, width=64)
    model = ATVSNet(ATVSNetConfig.tiny())
    adapt.adapt_scene(model, scene, steps=2, num_planes=8, pseudo_weight=0.0, progress=False)
    assert _cli_default("adapt_views") == adapt.ADAPT_VIEWS == 2
    assert asked == [1, 1]
    asked.clear()
    adapt.adapt_scene(
        model, scene, steps=1, views=3, num_planes=8, pseudo_weight=0.0, progress=False
    )
    assert asked == [2]


def test_reconstruct_map_record_names_the_adaptation_defaults(tmp_path, monkeypatch):
    """Maps made by ``reconstruct --adapt`` under other adaptation defaults are not reused: the
    record (each map's ``depth/NAME.json``) holds the pair size and the pseudo-label weight."""
    import types

    from atvsnet.pipelines.reconstruct import map_record

    (tmp_path / "scene").mkdir()
    (tmp_path / "scene" / "a.txt").write_text("x")
    (tmp_path / "w.pt").write_bytes(b"weights")
    ckpt = {"path": tmp_path / "w.pt"}
    opts = types.SimpleNamespace(
        method="atvsnet",
        num_planes=64,
        num_sources=2,
        checkpoint=str(tmp_path / "w.pt"),
        adapt=5,
        precision="fp32",
        device="cpu",
    )
    record = map_record(tmp_path / "scene", ckpt, opts)
    assert record["pseudo_weight"] == adapt.PSEUDO_WEIGHT
    assert record["adapt_views"] == adapt.ADAPT_VIEWS
    monkeypatch.setattr(adapt, "PSEUDO_WEIGHT", 0.0)
    assert map_record(tmp_path / "scene", ckpt, opts) != record
    plain = map_record(
        tmp_path / "scene", ckpt, types.SimpleNamespace(**{**vars(opts), "adapt": 0})
    )
    assert "pseudo_weight" not in plain
