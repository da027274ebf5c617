"""Output normals are oriented consistently and outward, on closed shapes of a few thousand points."""

from __future__ import annotations

import numpy as np
import pytest

import selfsample.orient as orient
from harness.shapes import cube_surface
from selfsample.io import PointCloud
from selfsample.labels import estimate_normals
from selfsample.orient import orient_normals
from selfsample.params import JobParams
from selfsample.pipeline import consolidate
from tests.engine.figures import check

N = 3000


def sphere_surface(n: int, seed: int = 0, noise: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    return pts + rng.normal(0.0, noise, pts.shape)


SHAPES = {
    "sphere": lambda seed: sphere_surface(N, seed=seed + 1),
    "noisy sphere": lambda seed: sphere_surface(N, seed=seed + 2, noise=0.01),
    "cube": lambda seed: cube_surface(N, seed=seed + 3),
    "noisy cube": lambda seed: cube_surface(N, noise=0.01, seed=seed + 4),
}


def outward_share(points: np.ndarray, normals: np.ndarray) -> float:
    return float((np.einsum("ij,ij->i", normals, points - points.mean(axis=0)) > 0).mean())


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_pca_normals_of_a_closed_shape_end_up_pointing_outward(shape, seed_of):
    pts = SHAPES[shape](seed_of(0))
    normals = estimate_normals(pts, 16)
    assert 0.2 < outward_share(pts, normals) < 0.8  # PCA gives no sign: a mix
    oriented = orient_normals(pts, normals)
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("outward share", outward_share(pts, oriented), ">=", 0.99)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", oriented, normals)), 1.0)  # signs changed, not directions


def test_each_separate_part_points_away_from_its_own_centre(seed_of):
    a, b = sphere_surface(1500, seed=seed_of(5)), sphere_surface(1500, seed=seed_of(6)) + np.array([5.0, 0.0, 0.0])
    pts = np.concatenate([a, b])
    oriented = orient_normals(pts, estimate_normals(pts, 16))
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("first part: outward share", outward_share(a, oriented[:1500]), ">=", 0.99)
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("second part: outward share", outward_share(b, oriented[1500:]), ">=", 0.99)


def test_the_input_normals_decide_the_sign_through_the_nearest_input_point(seed_of):
    scan = sphere_surface(2000, seed=seed_of(7))
    inward = -scan  # whatever the scan says, the output follows
    out = sphere_surface(N, seed=seed_of(8)) * 1.01
    oriented = orient_normals(out, estimate_normals(out, 16), scan, inward)
    # suite 0; worst of 10 seeds x 1 and 2 threads 0
    check("scan inward: outward share", outward_share(out, oriented), "<=", 0.01)
    oriented = orient_normals(out, estimate_normals(out, 16), scan, scan)
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("scan outward: outward share", outward_share(out, oriented), ">=", 0.99)


def test_a_cloud_larger_than_the_tree_limit_is_oriented_through_a_subset(monkeypatch, seed_of):
    monkeypatch.setattr(orient, "MST_MAX_POINTS", 1000)
    pts = cube_surface(N, seed=seed_of(9))
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("outward share", outward_share(pts, orient_normals(pts, estimate_normals(pts, 16))), ">=", 0.99)


def sphere_with_a_fin(seed: int) -> tuple[np.ndarray, int]:
    """A unit sphere and a thin fin sticking out of it along x (a rib, say): the point
    farthest from the centre is the fin's tip, whose normal is near perpendicular to
    its radius. Returns the points and how many of them are the sphere's."""
    rng = np.random.default_rng(seed)
    sphere = sphere_surface(3000, seed=seed)
    fin = np.c_[rng.uniform(0.98, 1.4, 300), np.zeros(300), rng.uniform(-0.06, 0.06, 300)]
    return np.vstack([sphere, fin]), len(sphere)


def test_a_part_with_a_fin_sticking_out_still_points_outward(seed_of):
    """The whole part's sign is its normals' flux, not its farthest point's say (the
    farthest point alone turns 6 of these 12 inward)."""
    shares = []
    for k in range(12):
        pts, n = sphere_with_a_fin(seed_of(100 + k))
        oriented = orient_normals(pts, estimate_normals(pts, 16))
        shares.append(outward_share(pts[:n], oriented[:n]))
    # suite 0.999; worst of 10 seeds x 1 and 2 threads 0.998
    check("least outward share of the sphere, of 12", min(shares), ">=", 0.99)


def test_degenerate_clouds_do_not_fail():
    assert orient_normals(np.empty((0, 3)), np.empty((0, 3))).shape == (0, 3)
    one = orient_normals(np.array([[1.0, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]]))
    assert one.shape == (1, 3)
    with pytest.raises(ValueError):
        orient_normals(np.zeros((3, 3)), np.zeros((2, 3)))


@pytest.mark.parametrize("post_filter", ["none", "bilateral", "bilateral_flat", "crease"])
def test_consolidated_output_normals_point_outward(post_filter, seed_of):
    pts = sphere_surface(2000, seed=seed_of(10), noise=0.005)
    params = JobParams(
        mode="denoise",
        max_iterations=5,
        min_iterations=0,
        points=3000,
        post_filter=post_filter,
        subset_size=256,
        batch_size=1,
        seed=seed_of(0),
    )
    result = consolidate(PointCloud(pts, None), params)
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("outward share", outward_share(result.points, result.normals), ">=", 0.99)


def test_consolidated_output_follows_the_scans_own_normals(seed_of):
    pts = sphere_surface(2000, seed=seed_of(11))
    params = JobParams(
        mode="denoise",
        max_iterations=5,
        min_iterations=0,
        points=3000,
        post_filter="none",
        subset_size=256,
        batch_size=1,
        seed=seed_of(0),
    )
    result = consolidate(PointCloud(pts, -pts), params)  # a scan whose normals point inward
    # suite 0; worst of 10 seeds x 1 and 2 threads 0
    check("outward share", outward_share(result.points, result.normals), "<=", 0.01)
