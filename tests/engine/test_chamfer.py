"""The Chamfer losses (selfsample/chamfer.py): the brute-force value and gradient, found through kNN; the plane variant's pull onto the surface under noisy targets, and its closed-form plane normals."""

import math

import pytest
import torch

from selfsample.chamfer import chamfer, plane_chamfer, smallest_eigenvector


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


def _noisy_plane(n: int, sigma: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(1, n, 2, generator=g, dtype=torch.float64)
    z = sigma * torch.randn(1, n, 1, generator=g, dtype=torch.float64)
    return torch.cat([xy, z], dim=-1)


def test_plane_chamfer_prefers_the_surface_under_the_noise_to_a_noisy_copy():
    targets = _noisy_plane(4000, 0.01, seed=1)
    on_surface = _noisy_plane(1000, 0.0, seed=2)
    noisy_copy = on_surface.clone()
    noisy_copy[..., 2] = _noisy_plane(1000, 0.01, seed=3)[..., 2]
    forward = [float(plane_chamfer(p, targets, backward_weight=0.0)) for p in (on_surface, noisy_copy)]
    assert forward[0] < 0.8 * forward[1]
    # ... and the whole loss tells the two apart by more than plain Chamfer does
    plane_gap = float(plane_chamfer(noisy_copy, targets) - plane_chamfer(on_surface, targets))
    plain_gap = float(chamfer(noisy_copy, targets, squared=False) - chamfer(on_surface, targets, squared=False))
    assert plane_gap > 1.2 * plain_gap > 0


def test_plane_chamfer_pulls_a_point_off_the_plane_along_the_normal():
    targets = _noisy_plane(2000, 0.0, seed=4)
    pred = torch.tensor([[[0.5, 0.5, 0.05]]], dtype=torch.float64, requires_grad=True)
    plane_chamfer(pred, targets, point_weight=0.0, backward_weight=0.0).backward()
    grad = pred.grad[0, 0]
    assert grad[2] > 0
    assert float(grad[:2].abs().max()) < 1e-6 * float(grad[2])


def test_plane_chamfer_of_a_set_with_itself_is_near_zero():
    p = _noisy_plane(500, 0.0, seed=5)
    assert float(plane_chamfer(p, p.clone())) < 1e-5


def test_smallest_eigenvector_matches_eigh_on_plane_like_covariances():
    g = torch.Generator().manual_seed(5)
    spread = torch.tensor([1.0, 0.6, 0.05], dtype=torch.float64)
    rotations = torch.linalg.qr(torch.randn(500, 3, 3, generator=g, dtype=torch.float64))[0]
    nb = (torch.randn(500, 8, 3, generator=g, dtype=torch.float64) * spread) @ rotations * 0.01
    dev = nb - nb.mean(dim=1, keepdim=True)
    cov = (dev.transpose(-1, -2) @ dev).float()
    ours = smallest_eigenvector(cov)
    reference = torch.linalg.eigh(cov.double())[1][..., 0].float()
    assert torch.allclose(ours.norm(dim=-1), torch.ones(500), atol=1e-5)
    cos = (ours * reference).sum(-1).abs()
    assert cos.min() > math.cos(math.radians(0.5))
