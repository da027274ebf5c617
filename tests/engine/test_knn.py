"""Neighbour search (selfsample/knn.py): the exact k nearest, on either device path, and a gather that keeps gradients."""

import multiprocessing
import signal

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


def test_gather_of_wide_features_gives_torch_gathers_values_and_gradients():
    # 8 channels and more take index_select, fewer torch.gather: both must agree with it.
    g = torch.Generator().manual_seed(2)
    for channels in (3, 8, 32):
        pts = torch.randn(2, 50, channels, generator=g, requires_grad=True)
        idx = torch.randint(0, 50, (2, 20, 4), generator=g)
        weights = torch.randn(2, 20, 4, channels, generator=g)
        (gather(pts, idx) * weights).sum().backward()
        ours = pts.grad.clone()
        pts.grad = None
        flat = idx.reshape(2, -1, 1).expand(-1, -1, channels)
        reference = torch.gather(pts, 1, flat).reshape(2, 20, 4, channels)
        (reference * weights).sum().backward()
        assert torch.equal(gather(pts, idx), reference)
        assert torch.allclose(ours, pts.grad, atol=1e-6)


def _search_in_child(queue) -> None:
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(2, 100, 3, generator=g)
    queue.put(knn(pts, pts, 4).shape)


def test_a_forked_child_searches_a_batch_after_its_parent_did():
    # The batch's searches run on a thread pool; a forked child (an RQ work
    # horse) has none of its parent's threads and must make its own.
    pts = torch.rand(2, 100, 3)
    assert knn(pts, pts, 4).shape == (2, 100, 4)
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_search_in_child, args=(queue,))
    child.start()
    child.join(timeout=30)
    assert child.exitcode == 0, "the child hung or failed searching"
    assert queue.get(timeout=5) == (2, 100, 4)


def test_an_alarm_during_a_batched_search_is_raised_after_it_not_inside_the_pool():
    # RQ's job timeout raises from SIGALRM's handler; the handler runs once
    # the search is done, not while the pool's threads still write its result.
    class Timeout(Exception):
        pass

    def on_alarm(signum, frame):
        raise Timeout

    previous = signal.signal(signal.SIGALRM, on_alarm)
    try:
        pts = torch.rand(2, 200_000, 3)
        signal.setitimer(signal.ITIMER_REAL, 0.01)
        with pytest.raises(Timeout):
            knn(pts, pts, 8)
        assert signal.getsignal(signal.SIGALRM) is on_alarm  # the job's handler is back
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert knn(torch.rand(2, 50, 3), torch.rand(2, 50, 3), 4).shape == (2, 50, 4)  # the pool still serves
