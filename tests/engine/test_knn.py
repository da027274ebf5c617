"""Neighbour search (selfsample/knn.py): the exact k nearest, on either device path, and a gather that keeps gradients."""

import pytest
import torch

from selfsample.knn import gather, knn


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
    assert pts.grad[0, 1].sum() == pytest.approx(9.0)  # picked 3 times x 3 coords
    assert pts.grad[0, 2].abs().sum() == 0


def test_the_dense_cuda_path_agrees_with_the_kdtree_path():
    """The CUDA code path (chunked cdist + topk) runs on CPU tensors too."""
    from selfsample.knn import _knn_dense, _knn_kdtree

    g = torch.Generator().manual_seed(2)
    q, r = torch.rand(2, 300, 3, generator=g), torch.rand(2, 500, 3, generator=g)
    assert torch.equal(_knn_dense(q, r, 4), _knn_kdtree(q, r, 4))
