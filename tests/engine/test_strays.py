"""Stray candidates (selfsample/strays.py): synthesised points far from every input point are dropped."""

import numpy as np

from harness.shapes import cube_surface
from tests.engine.figures import check


def test_strays_far_from_every_input_point_are_removed(seed_of):
    from selfsample.strays import keep_supported, support_ratio

    rng = np.random.default_rng(seed_of(0))
    surface = cube_surface(3000, seed=seed_of(9))
    strays = rng.uniform(-0.5, 0.5, (50, 3))  # deep inside the cube
    candidates = np.vstack([surface[:1000] + rng.normal(0, 0.005, (1000, 3)), strays])
    kept = keep_supported(candidates, surface, 1000, rng)
    assert kept.shape == (1000, 3)
    # suite 0.19; worst of 10 seeds x 1 and 2 threads 0.216
    check("largest support ratio kept", support_ratio(kept, surface).max(), "<=", 1.5)
    assert not np.isin(kept, strays).all(axis=1).any()


def test_most_points_a_few_noise_widths_off_the_surface_are_dropped_though_near_the_input(seed_of):
    from selfsample.strays import keep_supported, off_surface, support_ratio

    rng = np.random.default_rng(seed_of(1))
    surface = cube_surface(20000, noise=0.005, seed=seed_of(2))
    on = surface[:2000] + rng.normal(0, 0.002, (2000, 3))
    lifted = cube_surface(200, seed=seed_of(3))
    lifted = lifted[(np.abs(lifted) < 0.8).sum(axis=1) == 2][:40] * 1.02  # 0.02 off the faces, away from edges:
    # 4 noise widths, within the input's r_8
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("lifted: share the support test alone keeps", (support_ratio(lifted, surface) <= 1.5).mean(), ">", 0.5)
    # suite 3.8; worst of 10 seeds x 1 and 2 threads 3.57
    check("lifted: median off-surface score", np.median(off_surface(lifted, surface)), ">", 3.0)
    kept = keep_supported(np.vstack([on, lifted]), surface, 1900, rng)
    # suite 0; worst of 10 seeds x 1 and 2 threads 0.125
    check("lifted: share kept", np.isin(lifted, kept).all(axis=1).mean(), "<", 0.25)


def test_clean_input_loses_no_points_to_the_surface_test(seed_of):
    from selfsample.strays import off_surface

    surface = cube_surface(20000, seed=seed_of(5))
    on = cube_surface(2000, seed=seed_of(6))
    # suite 1; worst of 10 seeds x 1 and 2 threads 0.999
    check("share kept", (off_surface(on, surface) <= 3.0).mean(), ">", 0.995)
