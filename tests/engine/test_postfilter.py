"""The bilateral post-filter (CGAL): noise off a surface, edges kept, normals oriented."""

import numpy as np
import pytest

from harness.shapes import cube_distance, cube_surface
from selfsample.postfilter import bilateral_filter
from tests.engine.figures import check


def noisy_sphere(n: int, noise: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p + rng.normal(0, noise, p.shape), p


def test_one_pass_brings_a_noisy_sphere_closer_to_its_surface_keeping_order_and_count(seed_of):
    noisy, clean = noisy_sphere(6000, 0.01, seed=seed_of(0))
    out, normals = bilateral_filter(noisy, 1)
    assert out.shape == noisy.shape and normals.shape == noisy.shape
    before = np.abs(np.linalg.norm(noisy, axis=1) - 1).mean()
    after = np.abs(np.linalg.norm(out, axis=1) - 1).mean()
    # suite 0.673; worst of 10 seeds x 1 and 2 threads 0.716
    check("mean distance to the sphere, after / before", after / before, "<", 0.8)
    # suite 0.0338; worst of 10 seeds x 1 and 2 threads 0.0453
    check("largest move (points stay where they were, in order)", np.linalg.norm(out - noisy, axis=1).max(), "<", 0.1)


def test_normals_come_back_oriented_consistently_on_a_closed_shape(seed_of):
    noisy, clean = noisy_sphere(6000, 0.005, seed=seed_of(1))
    _, normals = bilateral_filter(noisy, 0)
    outward = np.sum(normals * clean, axis=1) > 0
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("share of the majority orientation", max(outward.mean(), 1 - outward.mean()), ">", 0.99)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)


def test_zero_passes_leaves_points_untouched():
    noisy, _ = noisy_sphere(2000, 0.01, seed=2)
    out, _ = bilateral_filter(noisy, 0)
    assert np.array_equal(out, noisy)


def test_edges_of_a_cube_stay_sharp(seed_of):
    """Edge-aware: a noisy cube gets closer to its faces, edges included."""
    pts = cube_surface(12000, noise=0.01, seed=seed_of(4))
    out, _ = bilateral_filter(pts, 2)
    near_edge = np.sort(np.abs(pts), axis=1)[:, 1] > 0.95  # two coordinates near +-1
    # suite 0.557; worst of 10 seeds x 1 and 2 threads 0.603
    check(
        "near edges: mean distance, after / before",
        cube_distance(out)[near_edge].mean() / cube_distance(pts)[near_edge].mean(),
        "<",
        1,
    )
    # suite 0.393; worst of 10 seeds x 1 and 2 threads 0.41
    check("mean distance, after / before", cube_distance(out).mean() / cube_distance(pts).mean(), "<", 0.7)


def test_negative_passes_are_refused():
    with pytest.raises(ValueError):
        bilateral_filter(np.zeros((100, 3)), -1)
