"""The unit of the refinement's geometric inputs: the plane span ``interval * D``."""

from __future__ import annotations

import pytest
import torch

from atvsnet.nn.refinement import geometric_inputs
from mvsgeom import plane_span


@pytest.mark.parametrize("D", [2, 3, 8, 32])
@pytest.mark.parametrize("interval", [0.01, 0.25, -0.05])
def test_plane_span_is_interval_times_D(D, interval):
    planes = (0.7 + interval * torch.arange(D, dtype=torch.float64))[None]
    assert torch.allclose(
        plane_span(planes), torch.tensor([abs(interval) * D], dtype=torch.float64)
    )


def test_geometric_inputs_are_in_units_of_the_span():
    """Identity cameras, constant maps: every channel is a known disparity over ``interval * D``."""
    D, interval, d0 = 8, 0.05, 0.1
    planes = (d0 + interval * torch.arange(D, dtype=torch.float64))[None]
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 3.5], [0, 0, 1]]], dtype=torch.float64)
    d_ref = torch.full((1, 1, 8, 16), 0.3, dtype=torch.float64)
    d_src = torch.full((1, 1, 8, 16), 0.2, dtype=torch.float64)
    x = geometric_inputs(d_ref, d_src, planes, K, K, torch.eye(4, dtype=torch.float64)[None])
    unit = interval * D
    d_i = planes[0, :, None, None]
    assert torch.allclose(x[0, 0], (0.3 - d_i).abs().expand(D, 8, 16) / unit)  # V_g^ref
    assert torch.allclose(x[0, 1], (0.2 - d_i).abs().expand(D, 8, 16) / unit)  # V_g^src
    assert torch.allclose(x[0, 2], torch.full((D, 8, 16), 0.1 / unit, dtype=torch.float64))  # e_g
    assert torch.allclose(
        x[0, 3], torch.full((D, 8, 16), (0.3 - d0) / unit, dtype=torch.float64)
    )  # d_ref
