"""The ``small`` preset: between tiny and paper in every size, builds, runs forward and backward
at 64x96 with V = 3, and is selectable as ``--config small``."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.loss import atvsnet_loss
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.options import CONFIGS, TrainOptions, build_config
from tests.test_model import make_inputs

SIZES = (
    "feature_channels",
    "fem_width",
    "low_level_channels",
    "low_level_units",
    "crm_channels",
    "refine_channels",
    "num_planes",
)


def n_params(cfg: ATVSNetConfig) -> int:
    return sum(p.numel() for p in ATVSNet(cfg).parameters())


def test_small_lies_between_tiny_and_paper():
    tiny, small, paper = ATVSNetConfig.tiny(), ATVSNetConfig.small(), ATVSNetConfig.paper()
    for name in SIZES:
        assert getattr(tiny, name) <= getattr(small, name) <= getattr(paper, name), name
    assert sum(tiny.fem_units) < sum(small.fem_units) < sum(paper.fem_units)
    n_tiny, n_small, n_paper = n_params(tiny), n_params(small), n_params(paper)
    assert 2 * n_tiny < n_small < n_paper / 2
    assert n_small == 1_028_226  # documented in docs/model.md and ATVSNetConfig.small


def test_small_forward_and_backward_at_64x96_with_three_views():
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.small())
    D = ATVSNetConfig.small().num_planes
    inputs = make_inputs(3, H=64, W=96, D=D, seed=1)
    out = model(**inputs, intermediates=True)
    assert out.disparity.shape == (1, 1, 64, 96)
    assert out.logits.shape == (1, D, 16, 24)
    assert torch.isfinite(out.disparity).all() and torch.isfinite(out.confidence).all()
    lo, hi = inputs["planes"].min(), inputs["planes"].max()
    assert ((out.initial_disparity >= lo - 1e-5) & (out.initial_disparity <= hi + 1e-5)).all()
    gt = 0.2 + 0.3 * torch.rand(
        1, 1, 64, 96, generator=torch.Generator().manual_seed(0)
    )  # GT disparity
    atvsnet_loss(model.train()(**inputs), gt).backward()  # the training loss reaches every weight
    grads = {n: p.grad for n, p in model.named_parameters()}
    assert not [n for n, g in grads.items() if g is None]
    assert not [n for n, g in grads.items() if not torch.isfinite(g).all()]


def test_config_small_is_selectable():
    assert "small" in CONFIGS
    assert TrainOptions(config="small").config == "small"
    cfg = build_config("small", {"norm": "instance"})
    assert cfg == dataclasses.replace(ATVSNetConfig.small(), norm="instance")
    with pytest.raises(ValueError, match="--config must be one of"):
        TrainOptions(config="medium")
