"""Synthetic clouds the engine tests make for themselves."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from benchmarks.cube_curve import cube_distance as _cube_distance
from benchmarks.cube_curve import edge_share as _edge_share


def cube_surface(n: int, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """n points uniformly on the surface of [-1, 1]^3, plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    axis = rng.integers(0, 3, n)
    sign = rng.choice([-1.0, 1.0], n)
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    pts[np.arange(n), axis] = sign
    return pts + rng.normal(0.0, noise, pts.shape)


# One definition of "distance to the cube" and "near an edge" for the tests
# and for the benchmark that reports the same measures.
cube_distance = _cube_distance
near_edge_share = _edge_share


@pytest.fixture(autouse=True)
def _one_thread():
    """Tests run beside each other on 2 cores; one torch thread each keeps
    timings sane and results identical across machines."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
