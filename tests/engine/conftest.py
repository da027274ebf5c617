"""Synthetic clouds the engine tests make for themselves."""

from __future__ import annotations

import numpy as np
import pytest
import torch


def cube_surface(n: int, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """n points uniformly on the surface of [-1, 1]^3, plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    axis = rng.integers(0, 3, n)
    sign = rng.choice([-1.0, 1.0], n)
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    pts[np.arange(n), axis] = sign
    return pts + rng.normal(0.0, noise, pts.shape)


def cube_distance(points: np.ndarray) -> np.ndarray:
    """Exact distance of each point to the surface of [-1, 1]^3."""
    a = np.abs(points)
    inside = (a <= 1.0).all(axis=1)
    return np.where(inside, 1.0 - a.max(axis=1), np.linalg.norm(np.maximum(a - 1.0, 0.0), axis=1))


def near_edge_share(points: np.ndarray, tol: float) -> float:
    """Share of points within ``tol`` of two faces at once: on a cube edge."""
    return float(((np.abs(np.abs(points) - 1.0) < tol).sum(axis=1) >= 2).mean())


@pytest.fixture(autouse=True)
def _one_thread():
    """Tests run beside each other on 2 cores; one torch thread each keeps
    timings sane and results identical across machines."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
