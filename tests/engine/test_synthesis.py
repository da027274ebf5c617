import numpy as np
import torch

from harness.shapes import cube_surface
from selfsample.network import Generator
from selfsample.sampling import SubsetSampler
from selfsample.synthesis import synthesise
from tests.engine.figures import check


def test_synthesis_returns_exactly_the_requested_count_in_chunks():
    pts = cube_surface(1000, seed=0).astype(np.float32)
    seen = []
    sources = SubsetSampler(None, 300, 0.5, 0.5, np.random.default_rng(0), n_points=len(pts))
    out = synthesise(
        Generator(),
        pts,
        2345,
        sources,
        torch.device("cpu"),
        batch=2,
        on_chunk=lambda done, total: seen.append((done, total)),
    )
    assert out.shape == (2345, 3)
    assert np.isfinite(out).all()
    assert seen[-1] == (2345, 2345)
    assert len(seen) > 1  # more than one chunk was needed


def test_untrained_network_reproduces_input_points(seed_of):
    """Near-zero initial offsets: every output lies next to an input point."""
    torch.manual_seed(seed_of(0))
    pts = cube_surface(800, seed=seed_of(1)).astype(np.float32)
    sources = SubsetSampler(None, 200, 0.5, 0.5, np.random.default_rng(seed_of(1)), n_points=len(pts))
    out = synthesise(Generator(), pts, 500, sources, torch.device("cpu"))
    d = np.linalg.norm(out[:, None, :] - pts[None, :, :], axis=2).min(axis=1)
    # suite 0.000458; worst of 10 seeds x 1 and 2 threads 0.000549
    check("farthest output from the input", d.max(), "<", 0.05)


def test_synthesis_feeds_subsets_distributed_like_the_training_sources(seed_of):
    """G is trained on sources with p_S positives; synthesis must feed the same
    mix (uniform subsets pushed sharp-mode points off the surface)."""
    torch.manual_seed(seed_of(0))
    pts = cube_surface(2000, seed=seed_of(2)).astype(np.float32)
    labels = pts[:, 0] > 0  # half the cube is 'positive'
    sources = SubsetSampler(labels, 400, 0.85, 0.1, np.random.default_rng(seed_of(3)))
    out = synthesise(Generator(), pts, 4000, sources, torch.device("cpu"))
    # Untrained G copies its sources, so the output's positive share is p_S.
    # suite 0; worst of 10 seeds x 1 and 2 threads 0
    check("|positive share - p_S|", abs((out[:, 0] > 0).mean() - 0.1), "<", 0.03)
