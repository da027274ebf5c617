"""Input outliers: stray returns go, sparse regions and noisy surfaces stay."""

import numpy as np

from harness.shapes import cube_surface
from selfsample.outliers import MAX_SHARE, drop_outliers, inlier_mask
from tests.engine.figures import check


def sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def test_stray_returns_scattered_around_a_scan_are_removed_and_the_surface_kept(seed_of):
    rng = np.random.default_rng(seed_of(0))
    surface = cube_surface(8000, noise=0.01, seed=seed_of(1))
    strays = rng.uniform(-1.6, 1.6, (160, 3))
    strays = strays[np.abs(strays).max(axis=1) > 1.15]  # clearly off the cube
    keep = inlier_mask(np.vstack([surface, strays]))
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("surface share kept", keep[:8000].mean(), ">", 0.995)
    # suite 0.934; worst of 10 seeds x 1 and 2 threads 0.894
    check("stray share removed", (~keep[8000:]).mean(), ">", 0.8)


def test_a_region_ten_times_sparser_is_not_mistaken_for_outliers(seed_of):
    rng = np.random.default_rng(seed_of(2))
    p = sphere(40000, rng)
    smooth = p[rng.random(len(p)) < 0.1 + 0.9 * (p[:, 0] + 1) / 2]  # density falling 10x along x
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("graded sphere: share kept", inlier_mask(smooth).mean(), ">=", 1)
    step = p[rng.random(len(p)) < np.where(p[:, 0] > 0, 1.0, 0.1)]  # one half 10x sparser, abruptly
    sparse_half = step[:, 0] < 0
    # suite 0.994; worst of 10 seeds x 1 and 2 threads 0.994
    check("sparse half: share kept (a few along the step go at most)", inlier_mask(step)[sparse_half].mean(), ">", 0.99)


def test_never_removes_more_than_the_cap():
    rng = np.random.default_rng(3)
    cloud = np.vstack([rng.normal(0, 0.001, (500, 3)), rng.uniform(-1, 1, (500, 3))])
    keep = inlier_mask(cloud)
    assert keep.sum() >= np.ceil((1 - MAX_SHARE) * len(cloud))


def test_tiny_clouds_are_kept_whole():
    assert inlier_mask(np.random.default_rng(0).normal(size=(10, 3))).all()


def test_dropping_outliers_of_a_synthesised_cloud_keeps_at_least_the_count_asked(seed_of):
    rng = np.random.default_rng(seed_of(5))
    surface = cube_surface(4000, noise=0.005, seed=seed_of(6))
    far = rng.uniform(-4.0, 4.0, (200, 3))
    far = far[np.abs(far).max(axis=1) > 2.0][:20]  # scattered well off the cube
    cleaned = drop_outliers(np.vstack([surface, far]), 3900)
    assert len(cleaned) >= 3900
    assert not np.isin(cleaned, far).all(axis=1).any()
    assert len(drop_outliers(np.vstack([surface, far]), 4020)) == 4020  # asked for all: none dropped
