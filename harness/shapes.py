"""Cubes: a shape whose surface is known exactly, so "closer to the surface" is measured.

Two samplers with their own seeded streams (kept apart, so that every test's
seeded cloud stays what its thresholds were set on): :func:`cube_points`
picks a face per point, :func:`cube_surface` an axis and a sign, plus noise.
:func:`cube_distance` and :func:`near_edge_share` are the measures the engine
tests and ``benchmarks/quality/cube_curve.py`` both report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def cube_points(n: int = 2000, seed: int = 0) -> np.ndarray:
    """Points on a cube's surface: flat faces and sharp edges, the sharp mode's case."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, 6, n)
    pts = rng.uniform(-1, 1, (n, 3))
    axis = face // 2
    pts[np.arange(n), axis] = np.where(face % 2 == 0, -1.0, 1.0)
    return pts


def write_cube(path: Path, n: int = 2000) -> Path:
    """A scan file of :func:`cube_points` (format from the extension)."""
    from selfsample.io import write_scan

    return write_scan(path, cube_points(n))


def cube_surface(n: int, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """n points uniformly on the surface of [-1, 1]^3, plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    axis = rng.integers(0, 3, n)
    sign = rng.choice([-1.0, 1.0], n)
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    pts[np.arange(n), axis] = sign
    return pts + rng.normal(0.0, noise, pts.shape)


def cube_distance(p: np.ndarray) -> np.ndarray:
    """Distance of each point to the surface of [-1, 1]^3 (inside or out)."""
    a = np.abs(p)
    inside = (a <= 1.0).all(axis=1)
    return np.where(inside, 1.0 - a.max(axis=1), np.linalg.norm(np.maximum(a - 1.0, 0.0), axis=1))


def near_edge_share(p: np.ndarray, tol: float = 0.1) -> float:
    """Share of points within ``tol`` of one of the cube's 12 edges (two coordinates near +-1)."""
    return float(((np.abs(np.abs(p) - 1.0) < tol).sum(axis=1) >= 2).mean())
