"""The paper config's parameter count, against the count implied by the release's layer list (docs/model.md).

The expected numbers are computed here from the release's layer list, written
out by hand, not from the model. Counting rules (docs/model.md): no conv has a bias; 2-D
BatchNorms have a scale and a shift (2 per channel); 3-D BatchNorms have no affine parameters
(the release: "BatchNorm without affine parameters"); the FEM's units are pre-activation
bottlenecks without channel reduction (norm, 1x1, norm, 3x3, norm, 1x1) with a 1x1 projection
shortcut where width or stride change.
"""

from __future__ import annotations

import pytest

from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet


def conv(k: int, c_in: int, c_out: int) -> int:
    return k * k * c_in * c_out


def conv3d(c_in: int, c_out: int) -> int:  # 3x3x3, also the transposed ones
    return 27 * c_in * c_out


def bn(c: int) -> int:
    return 2 * c


def unit(c_in: int, c_out: int, stride: int = 1) -> int:
    shortcut = conv(1, c_in, c_out) if (c_in != c_out or stride != 1) else 0
    return (
        bn(c_in)
        + conv(1, c_in, c_out)
        + bn(c_out)
        + conv(3, c_out, c_out)
        + bn(c_out)
        + conv(1, c_out, c_out)
        + shortcut
    )


def stage(c_in: int, c_out: int, units: int, stride: int = 1) -> int:
    return unit(c_in, c_out, stride) + (units - 1) * unit(c_out, c_out)


# FEM: stem 3x3 conv-BN-ReLU 32 stride 2, two more 32; stages 3 x 32, 8 x 64 (stride 2),
# 3 x 128 (dilation 2), 3 x 128 (dilation 4); SPP 4 x (3x3 conv-BN-ReLU 128 -> 32);
# fusion concat 64 + 128 + 4 x 32 = 320 -> 3x3 conv-BN-ReLU 128 -> 1x1 conv 32.
FEM = (
    conv(3, 3, 32)
    + bn(32)
    + 2 * (conv(3, 32, 32) + bn(32))
    + stage(32, 32, 3)
    + stage(32, 64, 8, stride=2)
    + stage(64, 128, 3)
    + stage(128, 128, 3)
    + 4 * (conv(3, 128, 32) + bn(32))
    + conv(3, 320, 128)
    + bn(128)
    + conv(1, 128, 32)
)
# low-level: 3 residual units of 16 (the first at stride 4) + 1x1 conv to 16.
LOW_LEVEL = stage(3, 16, 3, stride=4) + conv(1, 16, 16)


def hourglass(c_in: int, out: int = 8) -> int:
    """e1 = cb(x,16,2) e2 = cb(e1,32,2) e3 = cb(e2,64,2); skips cb(x,out) cb(.,16) cb(.,32);
    u2 = db(cb(e3,64),32) u1 = db(.,16) u0 = db(.,out)."""
    encoder = conv3d(c_in, 16) + conv3d(16, 32) + conv3d(32, 64)
    skips = conv3d(c_in, out) + conv3d(16, 16) + conv3d(32, 32)
    decoder = conv3d(64, 64) + conv3d(64, 32) + conv3d(32, 16) + conv3d(16, out)
    return encoder + skips + decoder


# CRM: hourglass 0 on the 64-ch concatenation, hourglasses 1, 2 on 8 ch; one 8 -> 1 head each.
CRM = hourglass(64) + 2 * hourglass(8) + 3 * conv3d(8, 1)
# Refinement: stems cb(48, 8) photometric (V_p 16 + e_p 16 + F^l_ref 16), cb(4, 8) geometric
# (V_g^ref, V_g^src, e_g, d_ref), cb(1, 8) logits, cb(1, 8) hull; U-Net on 32 ch; 8 -> 1 head.
REFINEMENT = (
    conv3d(48, 8) + conv3d(4, 8) + conv3d(1, 8) + conv3d(1, 8) + hourglass(32) + conv3d(8, 1)
)
# AAM: W_self and W_others, 3x3x3 8 -> 8 each; two of them (AAM1, AAM2).
AAM = 2 * conv3d(8, 8)

EXPECTED = {
    "features.fem": FEM,
    "features.low_level": LOW_LEVEL,
    "regularization": CRM,
    "refinement": REFINEMENT,
    "aam1": AAM,
    "aam2": AAM,
}


def _count(module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def paper_model() -> ATVSNet:
    return ATVSNet(ATVSNetConfig.paper())


def test_per_module_counts_match_the_layer_list(paper_model):
    actual = {name: _count(paper_model.get_submodule(name)) for name in EXPECTED}
    assert actual == EXPECTED


def test_total_count(paper_model):
    total = sum(EXPECTED.values())
    assert _count(paper_model) == total
    assert (total, FEM, LOW_LEVEL, CRM, REFINEMENT, AAM) == (
        3_272_054,
        2_023_840,
        8_806,
        913_032,
        319_464,
        3_456,
    )
