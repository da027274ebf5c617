"""Evening out the density of a synthesised cloud (sparse mode)."""

import numpy as np

from selfsample.evenness import even_subset, occupied_cells
from selfsample.labels import density
from tests.engine.figures import check


def graded_sphere(n: int, ratio: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n * 6, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    w = 1 + (ratio - 1) * (p[:, 0] + 1) / 2  # density rises `ratio`x along x
    return p[rng.choice(len(p), n, replace=False, p=w / w.sum())]


def rel_iqr(points: np.ndarray) -> float:
    d = density(points, 10)
    q25, q50, q75 = np.percentile(d, [25, 50, 75])
    return (q75 - q25) / q50


def test_the_kept_points_are_far_more_evenly_dense_than_a_random_subset(seed_of):
    cloud = graded_sphere(30000, 8.0, seed=seed_of(0))
    rng = np.random.default_rng(seed_of(1))
    even = even_subset(cloud, 6000, rng)
    plain = cloud[rng.choice(len(cloud), 6000, replace=False)]
    assert even.shape == (6000, 3)
    # suite 0.433; worst of 10 seeds x 1 and 2 threads 0.433
    check("density IQR, even / random", rel_iqr(even) / rel_iqr(plain), "<", 0.6)
    kept = np.isin(cloud, even).all(axis=1)
    # suite 3.67; worst of 10 seeds x 1 and 2 threads 3.49
    check(
        "kept share, sparse end / dense end", kept[cloud[:, 0] < -0.8].mean() / kept[cloud[:, 0] > 0.8].mean(), ">", 2
    )


def test_clumps_of_near_duplicates_count_once(seed_of):
    """What an oversampled synthesis looks like: every point repeated with jitter."""
    rng = np.random.default_rng(seed_of(2))
    base = graded_sphere(4000, 6.0, seed=seed_of(3))
    clumps = np.repeat(base, 5, axis=0) + rng.normal(0, 1e-4, (20000, 3))
    even = even_subset(clumps, 1500, rng)
    assert even.shape == (1500, 3)
    # suite 0.509; worst of 10 seeds x 1 and 2 threads 0.516
    check("density IQR, even / random", rel_iqr(even) / rel_iqr(base[rng.choice(4000, 1500, replace=False)]), "<", 0.7)


def test_asking_for_every_point_returns_the_cloud():
    cloud = graded_sphere(1000, 4.0)
    assert even_subset(cloud, 1000, np.random.default_rng(0)) is cloud


def test_exact_duplicates_still_give_the_count_asked():
    cloud = np.repeat(np.random.default_rng(0).normal(size=(50, 3)), 10, axis=0)
    assert even_subset(cloud, 200, np.random.default_rng(0)).shape == (200, 3)


def test_occupied_cells_keeps_the_first_point_of_every_cell_in_the_cells_order():
    rng = np.random.default_rng(4)
    pts = rng.uniform(-1, 1, (20_000, 3))
    origin, size = pts.min(axis=0), 0.05
    cells = np.floor((pts - origin) / size).astype(np.int64)
    expected = np.lexsort(cells.T[::-1])  # rows in lexicographic order, stable
    first = expected[np.r_[True, np.any(np.diff(cells[expected], axis=0) != 0, axis=1)]]
    assert np.array_equal(occupied_cells(pts, origin, size), first)
