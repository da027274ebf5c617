"""Input outliers: stray returns go, sparse regions and noisy surfaces stay."""

import numpy as np

from harness.shapes import cube_surface
from selfsample.outliers import MAX_SHARE, drop_outliers, inlier_mask


def sphere(n: int, rng: np.random.Generator) -> np.ndarray:
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def test_stray_returns_scattered_around_a_scan_are_removed_and_the_surface_kept():
    rng = np.random.default_rng(0)
    surface = cube_surface(8000, noise=0.01, seed=1)
    strays = rng.uniform(-1.6, 1.6, (160, 3))
    strays = strays[np.abs(strays).max(axis=1) > 1.15]  # clearly off the cube
    keep = inlier_mask(np.vstack([surface, strays]))
    assert keep[:8000].mean() > 0.995  # the noisy surface stays
    assert (~keep[8000:]).mean() > 0.9  # nearly every stray goes


def test_a_region_ten_times_sparser_is_not_mistaken_for_outliers():
    rng = np.random.default_rng(2)
    p = sphere(40000, rng)
    smooth = p[rng.random(len(p)) < 0.1 + 0.9 * (p[:, 0] + 1) / 2]  # density falling 10x along x
    assert inlier_mask(smooth).all()
    step = p[rng.random(len(p)) < np.where(p[:, 0] > 0, 1.0, 0.1)]  # one half 10x sparser, abruptly
    sparse_half = step[:, 0] < 0
    assert inlier_mask(step)[sparse_half].mean() > 0.99  # a few points along the step at most


def test_never_removes_more_than_the_cap():
    rng = np.random.default_rng(3)
    cloud = np.vstack([rng.normal(0, 0.001, (500, 3)), rng.uniform(-1, 1, (500, 3))])
    keep = inlier_mask(cloud)
    assert keep.sum() >= np.ceil((1 - MAX_SHARE) * len(cloud))


def test_tiny_clouds_are_kept_whole():
    assert inlier_mask(np.random.default_rng(0).normal(size=(10, 3))).all()


def test_dropping_outliers_of_a_synthesised_cloud_keeps_at_least_the_count_asked():
    rng = np.random.default_rng(5)
    surface = cube_surface(4000, noise=0.005, seed=6)
    far = rng.uniform(-4.0, 4.0, (200, 3))
    far = far[np.abs(far).max(axis=1) > 2.0][:20]  # scattered well off the cube
    cleaned = drop_outliers(np.vstack([surface, far]), 3900)
    assert len(cleaned) >= 3900
    assert not np.isin(cleaned, far).all(axis=1).any()
    assert len(drop_outliers(np.vstack([surface, far]), 4020)) == 4020  # asked for all: none dropped
