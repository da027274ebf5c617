"""The Chamfer loss (selfsample/chamfer.py): the brute-force value and gradient, found through kNN."""

import pytest
import torch

from selfsample.chamfer import chamfer


def brute_chamfer(p: torch.Tensor, q: torch.Tensor, squared: bool = True) -> torch.Tensor:
    d = torch.cdist(p, q)
    if squared:
        d = d.pow(2)
    return d.min(dim=2).values.mean(dim=1).mean() + d.min(dim=1).values.mean(dim=1).mean()


@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_matches_brute_force_value_and_gradient(squared):
    g = torch.Generator().manual_seed(0)
    p = torch.rand(2, 300, 3, generator=g, dtype=torch.float64, requires_grad=True)
    q = torch.rand(2, 250, 3, generator=g, dtype=torch.float64)
    ours = chamfer(p, q, squared=squared)
    ref = brute_chamfer(p, q, squared=squared)
    (g_ours,) = torch.autograd.grad(ours, p)
    (g_ref,) = torch.autograd.grad(ref, p)
    assert torch.allclose(ours, ref, atol=1e-10)
    assert torch.allclose(g_ours, g_ref, atol=1e-8)


def test_chamfer_of_a_set_with_itself_is_zero():
    p = torch.rand(1, 100, 3)
    assert float(chamfer(p, p.clone())) == pytest.approx(0.0, abs=1e-12)
