"""The demo: shipped weights, a picture panel and metrics, in seconds; the model beats the
oracle-constant baseline on fresh synthetic scenes."""

from __future__ import annotations

import json

import pytest

from atvsnet import weights
from atvsnet.pipelines.checkpoint import load_pretrained
from atvsnet.cli import main


@pytest.mark.skipif(weights.DEFAULT not in weights.available(), reason="shipped weights missing")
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


def test_panel_has_colour_bars_with_the_scales_ends(tmp_path):
    import torch
    from kornia.color import ColorMap, apply_colormap

    from mvsgeom.io import depth_panel as make_panel

    gt = torch.linspace(2, 4, 32 * 48).reshape(32, 48)
    rows = [dict(image=torch.rand(3, 32, 48), gt=gt, pred=gt * 1.1)]
    panel = make_panel(rows, tmp_path / "p.png", zoom=2)
    w, gap, h = 96, 4, 64
    yb = 18 + (h + gap) + 2 + 5  # the bars' middle row
    err_bar = panel[yb, 3 * (w + gap) :]
    assert err_bar[0].max() < 30 and err_bar[-1].min() > 225  # hot: black at 0 %, white at >= 30 %
    turbo = (
        apply_colormap(torch.tensor([[[[0.0, 1.0]]]]), ColorMap("turbo", num_colors=256))[0, :, 0]
        * 255
    ).round()
    depth_bar = panel[yb, w + gap : 3 * w + 2 * gap].astype(float)
    assert (
        abs(depth_bar[0] - turbo[:, 0].numpy()).max() <= 2
        and abs(depth_bar[-1] - turbo[:, 1].numpy()).max() <= 2
    )
