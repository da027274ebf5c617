"""Each benchmark measure on tiny inputs whose answer is known in advance."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from benchmarks.quality import metrics as m


@pytest.fixture(scope="module")
def cube() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(1.0, 1.0, 1.0))


@pytest.fixture(scope="module")
def cube_index(cube: trimesh.Trimesh) -> m.SurfaceIndex:
    return m.SurfaceIndex(cube, samples=20_000)


def grid(n: int, h: float) -> np.ndarray:
    ax = np.arange(n) * h
    return np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1).reshape(-1, 3)


# ---------------------------------------------------------------- sharp edges
def test_cube_has_its_twelve_edges_as_sharp_and_no_face_diagonal(cube):
    segs = m.sharp_edge_segments(cube, angle_deg=30.0)
    assert len(segs) == 12
    assert np.allclose(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1), 1.0)


def test_edge_samples_are_evenly_spaced_on_the_segments():
    seg = np.array([[[0.0, 0, 0], [1.0, 0, 0]], [[0.0, 0, 0], [0.0, 0.5, 0]]])
    pts = m.sample_segments(seg, spacing=0.1)
    assert len(pts) == 10 + 5
    assert np.allclose(pts[:10, 0], np.arange(10) * 0.1 + 0.05)
    assert np.allclose(pts[10:, 1], np.arange(5) * 0.1 + 0.05)


def test_perfect_edge_sampling_scores_f_of_one(cube, cube_index):
    edges = m.sample_segments(m.sharp_edge_segments(cube), 0.01)
    output = m.sample_segments(m.sharp_edge_segments(cube), 0.005)
    fs = m.edge_fscore(cube_index.distance(output), output, edges, tau=0.005)
    assert fs.precision == 1.0 and fs.recall == 1.0 and fs.f == 1.0


def test_a_missing_edge_costs_one_twelfth_of_recall(cube, cube_index):
    segs = m.sharp_edge_segments(cube)
    edges = m.sample_segments(segs, 0.01)
    output = m.sample_segments(segs[1:], 0.005)
    fs = m.edge_fscore(cube_index.distance(output), output, edges, tau=0.005)
    assert fs.precision == 1.0
    # the missing edge's end samples lie within tau of the neighbours' corners
    assert fs.recall == pytest.approx(11 / 12, abs=0.02)


def test_points_off_the_surface_have_zero_precision(cube, cube_index):
    edges = m.sample_segments(m.sharp_edge_segments(cube), 0.01)
    lifted = edges * 1.1  # every point moved outward, >= 0.05 off the cube
    fs = m.edge_fscore(cube_index.distance(lifted), lifted, edges, tau=0.01)
    assert fs.precision == 0.0 and fs.recall == 0.0 and fs.f == 0.0


# ------------------------------------------------------------------- density
def test_density_of_a_cubic_grid_is_k_over_spacing_cubed_inside():
    h = 0.1
    pts = grid(8, h)
    dens = m.knn_density(pts, k=6)
    interior = np.all((pts > h / 2) & (pts < 7 * h - h / 2), axis=1)
    assert np.allclose(dens[interior], 6 / h**3)


def test_uniform_grid_has_smaller_density_spread_than_a_two_density_cloud():
    rng = np.random.default_rng(0)
    uniform = grid(20, 0.05) + rng.normal(0, 1e-4, (8000, 3))
    dense = rng.uniform(0, 0.5, (4000, 3))
    sparse = rng.uniform(0.5, 1.5, (4000, 3))  # 8x the volume: 8x sparser
    two = np.vstack([dense, sparse])
    flat, mixed = m.density_spread(uniform), m.density_spread(two)
    assert flat.rel_iqr < 0.1
    assert mixed.rel_iqr > 1.0
    assert flat.rel_iqr < mixed.rel_iqr


def test_duplicate_points_read_as_very_dense_not_infinite():
    pts = np.vstack([np.zeros((12, 3)), np.random.default_rng(1).uniform(size=(20, 3))])
    assert np.all(np.isfinite(m.knn_density(pts, k=10)))


def test_random_subset_is_deterministic_and_keeps_smaller_clouds_whole():
    pts = np.random.default_rng(2).uniform(size=(1000, 3))
    a, b = m.random_subset(pts, 100, seed=3), m.random_subset(pts, 100, seed=3)
    assert len(a) == 100 and np.array_equal(a, b)
    assert m.random_subset(pts, 5000) is pts


# -------------------------------------------------------- distance to surface
def test_points_on_the_mesh_are_at_distance_zero():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    index = m.SurfaceIndex(sphere, samples=2_000)  # ~2 samples a face: exactness must not rely on them
    pts, _ = trimesh.sample.sample_surface(sphere, 2000, seed=4)
    assert index.distance(pts).max() < 1e-9


def test_distance_of_points_pushed_off_a_face_is_the_push(cube, cube_index):
    rng = np.random.default_rng(5)
    on_top = np.column_stack([rng.uniform(-0.4, 0.4, (500, 2)), np.full(500, 0.5)])
    offsets = rng.uniform(0.0, 0.05, 500)
    d = cube_index.distance(on_top + np.column_stack([np.zeros((500, 2)), offsets]))
    assert np.allclose(d, offsets, atol=1e-9)


def test_surface_index_agrees_with_brute_force_near_and_off_the_surface():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    index = m.SurfaceIndex(mesh, samples=1_000)
    rng = np.random.default_rng(6)
    near, _ = trimesh.sample.sample_surface(mesh, 200, seed=6)
    q = np.vstack([near + rng.normal(0, 0.02, near.shape), rng.normal(0, 0.6, (100, 3))])
    tri = np.repeat(mesh.triangles[None], len(q), axis=0).reshape(-1, 3, 3)
    rep = np.repeat(q, len(mesh.faces), axis=0)
    brute = np.linalg.norm(trimesh.triangles.closest_point(tri, rep) - rep, axis=1).reshape(len(q), -1).min(axis=1)
    assert np.allclose(index.distance(q), brute, atol=1e-9)


def test_outlier_share_counts_points_beyond_the_threshold():
    sd = m.surface_distance(np.array([0.0, 0.001, 0.002, 0.5]), outlier_threshold=0.01)
    assert sd.outlier_share == 0.25
    assert sd.mean == pytest.approx(0.12575)


def test_coverage_finds_a_hole_where_half_the_surface_is_empty():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    truth, _ = trimesh.sample.sample_surface(sphere, 4000, seed=7)
    full, _ = trimesh.sample.sample_surface(sphere, 4000, seed=8)
    half = full[full[:, 2] > 0]
    assert m.coverage_p95(truth, full) < 0.1
    assert m.coverage_p95(truth, half) > 0.5


# --------------------------------------------------------------------- normals
def test_pca_normal_error_is_zero_on_a_plane_and_the_tilt_on_a_tilted_one():
    rng = np.random.default_rng(9)
    plane = np.column_stack([rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)])
    query = plane[:50]
    up = np.tile([0.0, 0.0, 1.0], (50, 1))
    assert m.median_normal_error(query, up, plane, k=20) == pytest.approx(0.0, abs=1e-6)
    tilted = np.tile([0.0, np.sin(np.radians(30)), np.cos(np.radians(30))], (50, 1))
    assert m.median_normal_error(query, tilted, plane, k=20) == pytest.approx(30.0, abs=1e-6)


def test_normal_angle_ignores_orientation():
    a = np.array([[0.0, 0, 1], [1.0, 0, 0]])
    assert np.allclose(m.unoriented_angle_deg(a, -a), 0.0)


def test_more_points_on_each_side_of_an_edge_sharpen_pca_normals():
    """The paper's Table 2 effect: at the same k, a denser edge neighbourhood
    reaches less far over the edge, so normals near it get better."""
    rng = np.random.default_rng(10)

    def roof(n):  # two faces meeting at 90 degrees along the y axis
        u = rng.uniform(0, 1, n)
        y = rng.uniform(-1, 1, n)
        left = rng.uniform(size=n) < 0.5
        x = np.where(left, -u, 0.0)
        z = np.where(left, 0.0, -u)
        return np.column_stack([x, y, z])

    sparse_cloud, extra = roof(2000), roof(8000)
    query = np.column_stack([np.full(40, -0.03), rng.uniform(-0.5, 0.5, 40), np.zeros(40)])
    truth = np.tile([0.0, 0.0, 1.0], (40, 1))
    alone = m.median_normal_error(query, truth, sparse_cloud, k=30)
    joint = m.median_normal_error(query, truth, np.vstack([sparse_cloud, extra]), k=30)
    assert joint < alone
