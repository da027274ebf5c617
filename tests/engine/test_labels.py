"""Labels as the paper defines them: PCA normals, sharp edges of a cube, the sparse half of a cloud."""

from __future__ import annotations

import numpy as np
import pytest

from selfsample import labels as L
from selfsample.labels import density, estimate_normals, label_points, orient_outward, sharpness
from selfsample.params import Mode
from tests.engine.figures import check


def plane(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)])


def cube_surface(n: int = 6000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on the faces of [-1, 1]^3 and each point's distance to the nearest cube edge."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(0, 3, n)
    points[np.arange(n), axis] = rng.choice([-1.0, 1.0], n)
    free = np.abs(points)
    free[np.arange(n), axis] = 0.0
    return points, 1.0 - free.max(axis=1)


def sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def two_density_sphere(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A unit sphere sampled 5x more sparsely on its upper half; returns points and is_sparse."""
    rng = np.random.default_rng(seed)
    dense = sphere(8000, rng)
    sparse = sphere(1600, rng)
    points = np.vstack([dense[dense[:, 2] < 0], sparse[sparse[:, 2] >= 0]])
    return points, points[:, 2] >= 0


def test_normals_of_a_plane_are_plus_or_minus_z_and_unit():
    normals = estimate_normals(plane(2000), k=20)
    np.testing.assert_allclose(np.abs(normals[:, 2]), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)


def test_normals_of_a_tilted_offset_plane_follow_the_plane_across_chunks():
    """More points than one chunk, far from the origin: still the plane's normal everywhere."""
    rng = np.random.default_rng(3)
    n = L.CHUNK + 5000
    axis = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    points = plane(n) @ axis.T + [1e4, -2e4, 3e3]
    normals = estimate_normals(points, k=10)
    np.testing.assert_allclose(np.abs(normals @ axis[:, 2]), 1.0, atol=1e-6)


def test_normals_of_a_sphere_point_radially(seed_of):
    points = sphere(3000, np.random.default_rng(seed_of(1)))
    normals = estimate_normals(points, k=20)
    # suite 0.998; worst of 10 seeds x 1 and 2 threads 0.996
    check("least |cos| to the radius", np.abs(np.einsum("ij,ij->i", normals, points)).min(), ">", 0.99)


def test_orient_outward_flips_normals_away_from_the_centre(seed_of):
    points = sphere(2000, np.random.default_rng(seed_of(2)))
    oriented = orient_outward(points, estimate_normals(points, k=20))
    # suite 0.997; worst of 10 seeds x 1 and 2 threads 0.996
    check("least cos to the outward radius", np.einsum("ij,ij->i", oriented, points).min(), ">", 0.99)


def test_sharpness_is_zero_on_a_plane_and_high_on_cube_edges(seed_of):
    assert sharpness(plane(2000, seed=seed_of(0)), k=20).max() < 1e-6
    points, edge_distance = cube_surface(seed=seed_of(0))
    score = sharpness(points, k=20)
    # suite 5.04e+08; worst of 10 seeds x 1 and 2 threads 3.79e+08
    check(
        "mean score, edges / face centres",
        score[edge_distance < 0.05].mean() / score[edge_distance > 0.4].mean(),
        ">",
        10,
    )


def test_sharpness_uses_given_normals():
    points, _ = cube_surface(2000)
    normals = estimate_normals(points, k=20)
    np.testing.assert_allclose(sharpness(points, k=20, normals=normals), sharpness(points, k=20))
    flat = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    np.testing.assert_allclose(sharpness(points, k=20, normals=flat), 0.0, atol=1e-6)


def test_sharp_labels_mark_cube_edges_positive_and_face_centres_negative(seed_of):
    points, edge_distance = cube_surface(seed=seed_of(0))
    labels = label_points(points, Mode.sharp, k=20, seed=0)
    assert labels.dtype == bool and labels.shape == (len(points),)
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("sharp share at edges", labels[edge_distance < 0.05].mean(), ">", 0.95)
    # suite 0; worst of 10 seeds x 1 and 2 threads 0
    check("sharp share at face centres", labels[edge_distance > 0.4].mean(), "<", 0.02)
    # suite 0.297; worst of 10 seeds x 1 and 2 threads 0.3
    check("sharp share (above the mean: a minority, not everything)", labels.mean(), "<", 0.5)
    # suite 0.297; worst of 10 seeds x 1 and 2 threads 0.287
    check("sharp share (not none)", labels.mean(), ">", 0.1)


def test_sharp_labels_do_not_depend_on_point_order_or_units():
    points, _ = cube_surface(3000)
    labels = label_points(points, "sharp", k=20)
    order = np.random.default_rng(5).permutation(len(points))
    np.testing.assert_array_equal(label_points(points[order], "sharp", k=20), labels[order])
    np.testing.assert_array_equal(label_points(points * 1000.0 + 42.0, "sharp", k=20), labels)


def test_density_is_k_over_cubed_kth_neighbour_distance_on_a_grid():
    g = np.arange(10, dtype=float)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    d = density(grid, k=7)  # itself + 6 face neighbours at distance 1 for an interior point
    interior = np.all((grid > 0) & (grid < 9), axis=1)
    np.testing.assert_allclose(d[interior], 7.0)


def test_density_is_lower_where_the_cloud_is_sparser(seed_of):
    points, is_sparse = two_density_sphere(seed_of(0))
    d = density(points, k=10)
    # suite 9.48; worst of 10 seeds x 1 and 2 threads 9.23
    check("median density, dense / sparse half", np.median(d[~is_sparse]) / np.median(d[is_sparse]), ">", 3)


def test_sparse_labels_mark_the_sparse_half_positive(seed_of):
    points, is_sparse = two_density_sphere(seed_of(0))
    labels = label_points(points, Mode.sparse, k=10, seed=0)
    # suite 0.957; worst of 10 seeds x 1 and 2 threads 0.91
    check("sparse share, sparse half", labels[is_sparse].mean(), ">", 0.85)
    # suite 0.00175; worst of 10 seeds x 1 and 2 threads 0.00329
    check("sparse share, dense half", labels[~is_sparse].mean(), "<", 0.02)


def test_sparse_labels_are_reproducible_with_the_same_seed():
    points, _ = two_density_sphere()
    np.testing.assert_array_equal(
        label_points(points, "sparse", k=10, seed=7), label_points(points, "sparse", k=10, seed=7)
    )


def test_a_constant_density_has_no_sparse_points():
    """k-means would split identical values arbitrarily; nothing is sparser than the rest."""
    assert not L.sparse_labels(np.full(500, 3.5), seed=0).any()


def test_denoise_labels_are_all_negative():
    points, _ = cube_surface(1000)
    labels = label_points(points, Mode.denoise, k=20, seed=0)
    assert labels.shape == (1000,) and not labels.any()


@pytest.mark.parametrize("k", [2, 5000])
def test_k_outside_three_to_n_is_refused(k):
    with pytest.raises(ValueError, match="k="):
        estimate_normals(plane(100), k=k)
