"""The demo: shipped weights, a picture panel and metrics, in seconds; the model beats the
oracle-constant baseline on fresh synthetic scenes."""

from __future__ import annotations

import json

import pytest

from atvsnet import weights
from atvsnet.checkpoint import load_pretrained
from atvsnet.cli import main


@pytest.mark.skipif("tiny-synthetic" not in weights.available(), reason="shipped weights missing")
def test_demo_writes_panel_and_metrics(tmp_path, capsys):
    from PIL import Image

    assert main(["demo", "--out", str(tmp_path), "--no-progress"]) == 0
    panel = Image.open(tmp_path / "panel.png")
    assert panel.mode == "RGB" and panel.size[0] > panel.size[1] > 100
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert len(m["per_scene"]) == 4 and "protocol" in m
    assert m["model"]["L1_rel"] < m["median_baseline"]["L1_rel"]
    assert m["seconds"] < 120
    assert "GT-median" in capsys.readouterr().out


def test_shipped_weights_load_by_name():
    model = load_pretrained("tiny-synthetic")
    assert not model.training and model.config.crm_channels == 4
    with pytest.raises(ValueError, match="available"):
        weights.path("no-such-weights")
