"""Edge emphasis: the output draw keeps sharp-labelled points more often, the count exactly."""

import numpy as np

from harness.shapes import cube_surface
from selfsample.emphasis import edge_weighted_subset
from selfsample.labels import label_points
from selfsample.params import Mode
from tests.engine.figures import check


def kept_rates(points: np.ndarray, kept: np.ndarray) -> tuple[float, float]:
    """Shares of the sharp-labelled and of the flat points that were kept."""
    labels = label_points(points, Mode.sharp, 40)
    chosen = np.isin(points.view([("", points.dtype)] * 3).ravel(), kept.view([("", kept.dtype)] * 3).ravel())
    return float(chosen[labels].mean()), float(chosen[~labels].mean())


def test_a_weight_above_one_keeps_more_of_the_sharp_points(seed_of):
    pts = np.ascontiguousarray(cube_surface(8000, noise=0.005, seed=seed_of(1)))
    rng = np.random.default_rng(seed_of(0))
    weighted = edge_weighted_subset(pts, 4000, 3.0, 40, rng)
    assert weighted.shape == (4000, 3)
    sharp, flat = kept_rates(pts, np.ascontiguousarray(weighted))
    # suite 2.04; worst of 10 seeds x 1 and 2 threads 1.95
    check("kept share, sharp / flat", sharp / flat, ">", 1.5)


def test_a_weight_of_one_is_a_plain_random_draw(seed_of):
    pts = np.ascontiguousarray(cube_surface(8000, noise=0.005, seed=seed_of(1)))
    plain = edge_weighted_subset(pts, 4000, 1.0, 40, np.random.default_rng(seed_of(0)))
    sharp, flat = kept_rates(pts, np.ascontiguousarray(plain))
    # suite 0.00757; worst of 10 seeds x 1 and 2 threads 0.0165
    check("kept share, |sharp - flat|", abs(sharp - flat), "<", 0.05)


def test_asking_for_at_least_every_point_returns_them_all():
    pts = cube_surface(500, seed=2)
    assert edge_weighted_subset(pts, 500, 2.0, 40, np.random.default_rng(0)) is pts


def test_two_points_are_drawn_from_without_labels():
    pts = cube_surface(2, seed=3)
    assert edge_weighted_subset(pts, 1, 2.0, 40, np.random.default_rng(0)).shape == (1, 3)
