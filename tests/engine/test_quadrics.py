"""Quadric height fields: the fit, and output points held to the scan's surface."""

from __future__ import annotations

import numpy as np

from selfsample import quadrics
from selfsample.output import post_filter_output
from selfsample.params import JobParams
from selfsample.reference import noise_width
from tests.engine.figures import check

SIGMA = 0.0025


def _cylinder(n: int, radius: float, rng: np.random.Generator, sigma: float = SIGMA) -> np.ndarray:
    """A noisy sample of a cylinder's wall (axis z, height 0.6): a bore seen from inside."""
    angle = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-0.3, 0.3, n)
    points = np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1)
    return points + rng.normal(0, sigma, points.shape)


def _radial_error(points: np.ndarray, radius: float) -> np.ndarray:
    return np.abs(np.linalg.norm(points[:, :2], axis=1) - radius)


def test_fit_follows_a_sphere_cap_far_inside_its_sag_and_feet_land_on_it(seed_of):
    rng = np.random.default_rng(seed_of(0))
    theta, phi = rng.uniform(0, 0.15, (4, 40)), rng.uniform(0, 2 * np.pi, (4, 40))
    cap = 0.5 * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=2)
    quadric = quadrics.fit(cap)
    sag = np.ptp(cap[..., 2], axis=1)
    # suite 0.000445; worst of 10 seeds x 1 and 2 threads 0.000512
    check("worst fit rms / sag", np.max(quadric.rms / sag), "<", 0.05)
    probe = np.array([[0.01, -0.02, 0.5 + 0.01]] * 4)
    foot = quadric.foot(probe)
    assert np.allclose(np.linalg.norm(foot, axis=1), 0.5, atol=1e-4)


def test_points_thrown_off_a_bore_wall_go_back_onto_it_and_the_rest_stay(seed_of):
    rng = np.random.default_rng(seed_of(1))
    scan = _cylinder(20_000, 0.1, rng)
    clean = _cylinder(2_000, 0.1, rng, sigma=0.0)
    thrown = clean.copy()
    thrown[:200, :2] *= 1 + 5 * SIGMA / 0.1  # five noise widths outwards
    back = quadrics.onto_scan(thrown, scan, noise_width(scan))
    # suite 0.239; worst of 10 seeds x 1 and 2 threads 0.296
    check("thrown: median distance to the wall / sigma", np.median(_radial_error(back[:200], 0.1)) / SIGMA, "<", 1)
    # suite 0; worst of 10 seeds x 1 and 2 threads 0
    check("on the wall: moved share", np.mean(np.any(back[200:] != thrown[200:], axis=1)), "<", 0.02)
    # suite 1.17; worst of 10 seeds x 1 and 2 threads 1.65
    check("farthest from the wall / sigma", _radial_error(back, 0.1).max() / SIGMA, "<", 3)


def test_points_at_a_crease_the_quadric_does_not_fit_are_left_where_they_are(seed_of):
    """Across a sharp edge the quadric's own residual is large: the allowance follows
    it, so the crease is not rounded into the quadric."""
    rng = np.random.default_rng(seed_of(2))
    u = rng.uniform(-0.2, 0.2, 20_000)
    w = rng.uniform(0, 0.2, 20_000)
    side = rng.random(20_000) < 0.5
    scan = np.where(side[:, None], np.stack([u, w, np.zeros_like(u)], 1), np.stack([u, np.zeros_like(u), w], 1))
    scan += rng.normal(0, SIGMA, scan.shape)
    edge = np.stack([np.linspace(-0.15, 0.15, 300), np.zeros(300), np.zeros(300)], axis=1)
    moved = np.linalg.norm(quadrics.onto_scan(edge, scan, noise_width(scan)) - edge, axis=1)
    # suite 0; worst of 10 seeds x 1 and 2 threads 0.00667
    check("moved share of the edge", np.mean(moved > 0), "<", 0.2)
    # suite 0; worst of 10 seeds x 1 and 2 threads 2.88
    check("farthest move / sigma", moved.max() / SIGMA, "<", 4)


def test_post_filter_holds_the_output_to_the_scan_where_no_crease_takes_it(seed_of):
    """Sharp mode's post-filter on a bore: points the network threw outwards, which
    the bilateral filter alone leaves off the wall, come back given the scan."""
    rng = np.random.default_rng(seed_of(3))
    scan = _cylinder(8_000, 0.1, rng)
    output = _cylinder(16_000, 0.1, rng)
    output[:160, :2] *= 1 + 5 * SIGMA / 0.1
    params = JobParams(mode="sharp").resolved()
    alone, _ = post_filter_output(output, params)
    held, _ = post_filter_output(output, params, scan)
    # suite 0.713; worst of 10 seeds x 1 and 2 threads 0.65
    check("without the scan: thrown share still off", np.mean(_radial_error(alone[:160], 0.1) > 3 * SIGMA), ">", 0.5)
    # suite 0; worst of 10 seeds x 1 and 2 threads 0.00625
    check("with the scan: thrown share still off", np.mean(_radial_error(held[:160], 0.1) > 3 * SIGMA), "<", 0.05)
    mean_error = np.mean(_radial_error(held, 0.1)) / np.mean(_radial_error(alone, 0.1))
    # suite 0.541; worst of 10 seeds x 1 and 2 threads 0.559
    check("mean distance to the wall, with / without the scan", mean_error, "<=", 1)
