"""AttentionalAggregation: AAM (paper Eq. 9-10), AttSets, mean pooling."""

from __future__ import annotations

import itertools

import pytest
import torch
import torch.nn.functional as F

from atvsnet.nn.aggregation import AttentionalAggregation

KINDS = ("aam", "attsets", "mean")


def _volumes(
    n: int, *, seed: int = 0, shape=(2, 4, 8, 6, 5), dtype=torch.float64
) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(shape, generator=g, dtype=dtype) for _ in range(n)]


def _module(kind: str, *, seed: int = 0, channels: int = 4) -> AttentionalAggregation:
    torch.manual_seed(seed)
    return AttentionalAggregation(channels, kind=kind).double()


def _reference(module: AttentionalAggregation, volumes: list[torch.Tensor]) -> torch.Tensor:
    """Eq. 9-10 written literally: a sum over m != n, a softmax over views by hand."""
    f = lambda c, conv: F.relu(conv(c))  # noqa: E731
    if module.kind == "mean":
        return sum(volumes) / len(volumes)
    scores = []
    for n, c_n in enumerate(volumes):
        a = f(c_n, module.w_self)
        if module.kind == "aam":
            for m, c_m in enumerate(volumes):
                if m != n:
                    a = a + f(c_m, module.w_others)
        scores.append(a)
    exp = [torch.exp(a) for a in scores]
    total = sum(exp)
    return sum(e / total * c for e, c in zip(exp, volumes))


@pytest.mark.parametrize("kind", KINDS)
def test_matches_the_equations(kind):
    module, volumes = _module(kind), _volumes(4)
    torch.testing.assert_close(module(volumes), _reference(module, volumes), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_one_view_is_the_identity(kind):
    (volume,) = _volumes(1)
    assert torch.equal(_module(kind)([volume]), volume)


@pytest.mark.parametrize("kind", KINDS)
def test_identical_views_return_that_view(kind):
    (volume,) = _volumes(1, seed=3)
    for n in (2, 3, 5):
        torch.testing.assert_close(_module(kind)([volume] * n), volume, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_permutation_invariant(kind):
    module, volumes = _module(kind), _volumes(4, seed=1)
    expected = module(volumes)
    for perm in itertools.permutations(range(4)):
        torch.testing.assert_close(
            module([volumes[i] for i in perm]), expected, rtol=1e-12, atol=1e-12
        )


@pytest.mark.parametrize("kind", KINDS)
def test_stacked_tensor_equals_list(kind):
    module, volumes = _module(kind), _volumes(3)
    torch.testing.assert_close(module(torch.stack(volumes, dim=1)), module(volumes))


def test_is_a_convex_combination_per_voxel():
    volumes = _volumes(3, seed=5)
    out = _module("aam")(volumes)
    stacked = torch.stack(volumes)
    assert (out <= stacked.max(0).values + 1e-12).all() and (
        out >= stacked.min(0).values - 1e-12
    ).all()


def test_aam_differs_from_attsets_when_w_others_matters():
    volumes = _volumes(3, seed=2)
    aam, attsets = _module("aam"), _module("attsets")
    attsets.w_self.weight.data.copy_(aam.w_self.weight.data)
    assert not torch.allclose(aam(volumes), attsets(volumes))
    aam.w_others.weight.data.zero_()  # W_others = 0: AAM is AttSets
    torch.testing.assert_close(aam(volumes), attsets(volumes))


def test_parameters_per_kind():
    count = lambda kind: sum(p.numel() for p in AttentionalAggregation(8, kind=kind).parameters())  # noqa: E731
    assert (count("aam"), count("attsets"), count("mean")) == (2 * 8 * 8 * 27, 8 * 8 * 27, 0)


def test_gradients_reach_both_weights_and_inputs():
    module = _module("aam")
    volumes = [v.requires_grad_() for v in _volumes(3)]
    (module(volumes) * torch.randn(2, 4, 8, 6, 5, dtype=torch.float64)).sum().backward()
    for g in [module.w_self.weight.grad, module.w_others.weight.grad] + [v.grad for v in volumes]:
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0


def test_errors():
    with pytest.raises(ValueError, match="kind must be one of"):
        AttentionalAggregation(4, kind="max")
    module = _module("aam")
    with pytest.raises(ValueError, match="at least one volume"):
        module([])
    with pytest.raises(ValueError, match="one shape"):
        module([torch.zeros(1, 4, 8, 2, 2), torch.zeros(1, 4, 8, 2, 3)])
