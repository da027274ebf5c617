import pytest
import torch

from selfsample.chamfer import chamfer
from selfsample.knn import gather, knn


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


def test_knn_returns_nearest_first_and_matches_cdist():
    g = torch.Generator().manual_seed(1)
    q = torch.rand(2, 64, 3, generator=g)
    r = torch.rand(2, 200, 3, generator=g)
    idx = knn(q, r, 5)
    ref = torch.cdist(q, r).topk(5, dim=-1, largest=False).indices
    assert idx.shape == (2, 64, 5)
    assert torch.equal(idx, ref)


def test_knn_refuses_more_neighbours_than_points():
    with pytest.raises(ValueError, match="exceeds"):
        knn(torch.rand(1, 4, 3), torch.rand(1, 3, 3), 4)


def test_gather_keeps_gradient_through_the_gathered_points():
    pts = torch.rand(1, 10, 3, requires_grad=True)
    idx = torch.tensor([[[0, 1], [1, 1]]])
    out = gather(pts, idx)
    out.sum().backward()
    assert out.shape == (1, 2, 2, 3)
    assert pts.grad[0, 1].sum() == pytest.approx(9.0)   # picked 3 times x 3 coords
    assert pts.grad[0, 2].abs().sum() == 0


def test_the_dense_cuda_path_agrees_with_the_kdtree_path():
    """The CUDA code path (chunked cdist + topk) runs on CPU tensors too."""
    from selfsample.knn import _knn_dense, _knn_kdtree

    g = torch.Generator().manual_seed(2)
    q, r = torch.rand(2, 300, 3, generator=g), torch.rand(2, 500, 3, generator=g)
    assert torch.equal(_knn_dense(q, r, 4), _knn_kdtree(q, r, 4))
