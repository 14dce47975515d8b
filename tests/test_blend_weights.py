"""atvsnet/pipelines/blend.py: the blend of two checkpoints is the weighted mean of their tensors."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from atvsnet.cli import main
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.blend import blend, blend_checkpoints
from atvsnet.pipelines.checkpoint import load_model, save_weights


def _weights(tmp_path, seed, name, config=None):
    torch.manual_seed(seed)
    model = ATVSNet(config or ATVSNetConfig.tiny())
    return model.state_dict(), save_weights(
        model.config, model.state_dict(), tmp_path / name, step=seed
    )


def test_blend_is_the_weighted_mean_and_its_ends_are_the_inputs(tmp_path):
    a, pa = _weights(tmp_path, 1, "a.pt")
    b, pb = _weights(tmp_path, 2, "b.pt")
    for t in (0.0, 0.3, 1.0):
        out = tmp_path / f"blend{t}.pt"
        assert (
            main(["blend", str(pa), str(pb), "--t", str(t), "--out", str(out), "--max-side", "320"])
            == 0
        )
        model, config, ckpt = load_model(out)
        assert config.max_side == 320 and ckpt["step"] == 2 and f"{t:g} x {pb}" in ckpt["note"]
        for k, v in model.state_dict().items():
            want = (
                a[k] if t == 0 else b[k] if t == 1 else (1 - t) * a[k].double() + t * b[k].double()
            )
            assert torch.allclose(v.double(), want.double(), rtol=0, atol=1e-7), k
            if t in (0, 1):
                assert torch.equal(v, want), k  # the ends are the inputs bit for bit


def test_blend_refuses_other_networks_and_bad_weights(tmp_path, capsys):
    _, pa = _weights(tmp_path, 1, "a.pt")
    _, pc = _weights(tmp_path, 3, "c.pt", dataclasses.replace(ATVSNetConfig.tiny(), crm_channels=6))
    assert main(["blend", str(pa), str(pc), "--t", "0.5", "--out", str(tmp_path / "x.pt")]) == 2
    assert "different configs" in capsys.readouterr().err
    with pytest.raises(ValueError, match="different configs"):
        blend_checkpoints(pa, pc, t=0.5, out=tmp_path / "x.pt")
    with pytest.raises(ValueError, match="t: expected"):
        blend({}, {}, 1.5)
    with pytest.raises(ValueError, match="shapes"):
        blend({"w": torch.zeros(2)}, {"w": torch.zeros(3)}, 0.5)
    assert not (tmp_path / "x.pt").exists()
