"""Stray candidates (selfsample/strays.py): synthesised points far from every input point are dropped."""

import numpy as np

from tests.support.shapes import cube_surface


def test_strays_far_from_every_input_point_are_removed():
    from selfsample.strays import keep_supported, support_ratio

    rng = np.random.default_rng(0)
    surface = cube_surface(3000, seed=9)
    strays = rng.uniform(-0.5, 0.5, (50, 3))  # deep inside the cube
    candidates = np.vstack([surface[:1000] + rng.normal(0, 0.005, (1000, 3)), strays])
    kept = keep_supported(candidates, surface, 1000, rng)
    assert kept.shape == (1000, 3)
    assert (support_ratio(kept, surface) <= 1.5).all()
    assert not np.isin(kept, strays).all(axis=1).any()
