"""Plane-arc-plane: a fillet's radius is recovered from noisy samples, and points project onto it."""

import numpy as np
import pytest

from selfsample.fillets import Wedge, best_radius, distances, misfit, project
from tests.engine.figures import check


def filleted_section(n: int, angle_deg: float, radius: float, seed: int = 0) -> tuple[np.ndarray, Wedge]:
    """Samples of two faces meeting along z at ``angle_deg`` (face a: y = 0, x < 0),
    joined by a fillet of ``radius``, and the wedge of the two exact planes."""
    rng = np.random.default_rng(seed)
    phi = np.radians(angle_deg)
    ta, tb = np.array([-1.0, 0.0]), np.array([-np.cos(phi), -np.sin(phi)])  # the faces' directions
    na, nb = np.array([0.0, -1.0]), np.array([-np.sin(phi), np.cos(phi)])  # their normals, into the wedge
    t = radius / np.tan(phi / 2)  # where the fillet touches each face
    s = t + rng.uniform(0, 0.5, n)
    part = rng.integers(0, 3, n)
    xy = np.where((part == 0)[:, None], s[:, None] * ta, s[:, None] * tb)
    if radius:
        start, end = np.arctan2(-na[1], -na[0]), np.arctan2(-nb[1], -nb[0])
        angle = start + rng.uniform(0, 1, n) * np.angle(np.exp(1j * (end - start)))
        xy = np.where((part == 2)[:, None], t * ta + radius * na + radius * np.c_[np.cos(angle), np.sin(angle)], xy)
    pts = np.c_[xy, rng.uniform(-0.5, 0.5, n)]
    plane = lambda d, nrm: (np.array([[*(0.3 * d), 0.0]]), np.array([[*nrm, 0.0]]))  # noqa: E731
    return pts, Wedge.of(*plane(ta, na), *plane(tb, nb))


@pytest.mark.parametrize("angle_deg", [60.0, 90.0, 120.0])
def test_points_on_a_fillet_lie_on_the_plane_arc_plane_of_its_radius(angle_deg):
    pts, wedge = filleted_section(3000, angle_deg, 0.05)
    radii = np.array([[0.0, 0.025, 0.05, 0.1]])
    rms = np.sqrt((distances(pts[None], wedge, radii) ** 2).mean(axis=2))[0]
    assert rms[2] < 1e-9 and rms.argmin() == 2
    assert np.allclose(project(pts, _rows(wedge, len(pts)), np.full(len(pts), 0.05)), pts, atol=1e-9)


def test_a_noisy_fillet_gets_its_radius_back_and_a_noisy_crease_gets_none(seed_of):
    radii = np.array([[0.0, 0.01, 0.02, 0.03, 0.04, 0.06]])
    rng = np.random.default_rng(seed_of(1))
    for radius in (0.03, 0.0):
        pts, wedge = filleted_section(3000, 90.0, radius, seed=seed_of(2))
        noisy = pts + rng.normal(0, 0.0025, pts.shape)
        found = best_radius(misfit(noisy[None], wedge, radii), radii, 0.0025)[0][0]
        # suite 0; worst of 10 seeds x 1 and 2 threads 0
        check(f"radius {radius}: error of the radius found", abs(found - radius), "<", 0.005)


def test_with_radius_zero_a_point_goes_onto_the_nearer_face_or_the_line():
    _, wedge = filleted_section(10, 90.0, 0.0)
    pts = np.array([[-0.3, 0.02, 0.1], [0.02, 0.01, 0.0]])  # above face a; outside the wedge's corner
    out = project(pts, _rows(wedge, 2), np.zeros(2))
    assert np.allclose(out, [[-0.3, 0.0, 0.1], [0.0, 0.0, 0.0]])


def test_a_point_off_the_corner_goes_onto_the_arc_not_the_line():
    _, wedge = filleted_section(10, 90.0, 0.0)
    out = project(np.array([[0.05, 0.05, 0.0]]), wedge, np.array([0.1]))
    apex = -0.1 + 0.1 / np.sqrt(2)
    assert np.allclose(out, [[apex, apex, 0.0]])


def _rows(wedge: Wedge, n: int) -> Wedge:
    return Wedge(*(np.repeat(getattr(wedge, f), n, axis=0) for f in ("e1", "e2", "origin", "cos_phi", "sin_phi")))


@pytest.mark.parametrize("angle_deg", [45.0, 90.0, 150.0])
def test_the_misfit_sums_the_squared_distances_to_each_plane_arc_plane(angle_deg):
    rng = np.random.default_rng(3)
    pts, _ = filleted_section(64 * 40, angle_deg, 0.04)
    pts = (pts + rng.normal(0, 0.03, pts.shape)).reshape(64, 40, 3)  # around the corner and past it
    _, one = filleted_section(10, angle_deg, 0.0)
    wedge = _rows(one, 64)
    radii = rng.uniform(0, 0.1, (64, 6))
    radii[:, 0] = 0.0
    expected = np.stack([(distances(pts, wedge, radii[:, j : j + 1])[:, 0] ** 2).sum(axis=1) for j in range(6)], axis=1)
    assert np.allclose(misfit(pts, wedge, radii), expected, rtol=1e-9, atol=1e-12)
