import numpy as np
import torch

from selfsample.network import Generator
from selfsample.sampling import SubsetSampler
from selfsample.synthesis import synthesise

from tests.engine.conftest import cube_surface


def test_synthesis_returns_exactly_the_requested_count_in_chunks():
    pts = cube_surface(1000, seed=0).astype(np.float32)
    seen = []
    sources = SubsetSampler(None, 300, 0.5, 0.5, np.random.default_rng(0), n_points=len(pts))
    out = synthesise(Generator(), pts, 2345, sources, torch.device("cpu"),
                     batch=2, on_chunk=lambda done, total: seen.append((done, total)))
    assert out.shape == (2345, 3)
    assert np.isfinite(out).all()
    assert seen[-1] == (2345, 2345)
    assert len(seen) > 1                      # more than one chunk was needed


def test_untrained_network_reproduces_input_points():
    """Near-zero initial offsets: every output lies next to an input point."""
    torch.manual_seed(0)
    pts = cube_surface(800, seed=1).astype(np.float32)
    sources = SubsetSampler(None, 200, 0.5, 0.5, np.random.default_rng(1), n_points=len(pts))
    out = synthesise(Generator(), pts, 500, sources, torch.device("cpu"))
    d = np.linalg.norm(out[:, None, :] - pts[None, :, :], axis=2).min(axis=1)
    assert d.max() < 0.05
