"""Crease projection: rounded creases become sharp again, flats and smooth curves stay put."""

import numpy as np
import pytest

from selfsample import creases
from selfsample.creases import project_to_creases
from tests.engine.figures import check


def rounded_wedge(n: int, radius: float, concave: bool = False, seed: int = 0) -> np.ndarray:
    """The two faces y=0 (x<0) and x=0 (y<0) of a 90-degree crease along z, the
    crease rounded by a fillet of ``radius`` (the way G cuts a convex edge);
    ``concave`` mirrors it into an inside corner (faces on x>0 and y>0)."""
    rng = np.random.default_rng(seed)
    # arc length across the profile: face, quarter circle, face
    face = 0.5 - radius
    arc = np.pi / 2 * radius
    s = rng.uniform(0, 2 * face + arc, n)
    z = rng.uniform(-0.5, 0.5, n)
    xy = np.empty((n, 2))
    on_a, on_arc = s < face, (s >= face) & (s < face + arc)
    on_b = ~(on_a | on_arc)
    xy[on_a] = np.c_[-(0.5 - s[on_a]), np.zeros(on_a.sum())]
    t = (s[on_arc] - face) / radius  # 0..pi/2, from face a round to face b
    xy[on_arc] = np.c_[-radius + radius * np.sin(t), -radius + radius * np.cos(t)]
    xy[on_b] = np.c_[np.zeros(on_b.sum()), -(s[on_b] - face - arc + radius)]
    if concave:
        xy = -xy
    return np.c_[xy, z]


def wedge_distance(p: np.ndarray) -> np.ndarray:
    """Distance to the sharp wedge: the faces x=0 and y=0 of the quadrant x<=0, y<=0."""
    x, y = np.abs(p[:, 0]), np.abs(p[:, 1])
    return np.where(
        (p[:, 0] <= 0) & (p[:, 1] <= 0), np.minimum(x, y), np.hypot(np.maximum(p[:, 0], 0), np.maximum(p[:, 1], 0))
    )


def near_crease(p: np.ndarray, tol: float) -> int:
    return int((np.hypot(p[:, 0], p[:, 1]) <= tol).sum())


@pytest.mark.parametrize("concave", [False, True])
def test_a_rounded_crease_is_projected_back_onto_its_two_faces_and_its_edge(concave, seed_of):
    pts = rounded_wedge(20_000, radius=0.02, concave=concave, seed=seed_of(0))
    sign = -1.0 if concave else 1.0
    before = wedge_distance(sign * pts)
    out, moved = project_to_creases(pts, np.ones(len(pts), dtype=bool))
    after = wedge_distance(sign * out)
    rounded = before > 0.004
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("moved share", moved[rounded].mean(), ">", 0.8)
    # suite 0.141; worst of 10 seeds x 1 and 2 threads 0.241
    check("median distance after / before", np.median(after[rounded]) / np.median(before[rounded]), "<", 0.3)
    assert near_crease(pts, 0.005) == 0
    # suite 529; worst of 10 seeds x 1 and 2 threads 474
    check("points on the edge itself", near_crease(out, 0.005), ">", 200)


def test_points_on_a_single_plane_do_not_move(seed_of):
    rng = np.random.default_rng(seed_of(1))
    pts = np.c_[rng.uniform(-1, 1, (5000, 2)), rng.normal(0, 0.002, 5000)]
    out, moved = project_to_creases(pts, np.ones(len(pts), dtype=bool))
    assert not moved.any() and np.array_equal(out, pts)


def test_a_smooth_cylinder_is_not_mistaken_for_a_crease(seed_of):
    """Across a neighbourhood the normals of a wide cylinder turn by well under
    the split angle: no two faces, so no point moves."""
    rng = np.random.default_rng(seed_of(2))
    angle, z = rng.uniform(0, 2 * np.pi, 20_000), rng.uniform(-1, 1, 20_000)
    pts = np.c_[np.cos(angle), np.sin(angle), z]
    _, moved = project_to_creases(pts, np.ones(len(pts), dtype=bool))
    # suite 0; worst of 10 seeds x 1 and 2 threads 0
    check("moved share", moved.mean(), "<", 0.01)


def test_only_the_selected_points_move():
    pts = rounded_wedge(8000, radius=0.02, seed=3)
    which = np.zeros(len(pts), dtype=bool)
    which[::2] = True
    out, moved = project_to_creases(pts, which)
    assert not moved[~which].any()
    assert np.array_equal(out[~which], pts[~which])
    assert moved[which].any()


def test_too_few_points_come_back_unchanged():
    pts = rounded_wedge(10, radius=0.02)
    out, moved = project_to_creases(pts, np.ones(10, dtype=bool))
    assert np.array_equal(out, pts) and not moved.any()


def _noisy(pts: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    return pts + np.random.default_rng(seed).normal(0, sigma, pts.shape)


def test_given_the_scan_a_real_fillet_is_left_round_while_a_rounded_crease_is_sharpened(seed_of):
    """G rounds creases, so its output cannot tell a rounded crease from a fillet; the
    scan can: a scan of a fillet keeps the output round, a scan of a crease lets it move."""
    output = rounded_wedge(20_000, radius=0.03, seed=seed_of(4))  # what G made of either part
    which = np.ones(len(output), dtype=bool)
    fillet_scan = _noisy(rounded_wedge(20_000, radius=0.04, seed=seed_of(5)), 0.0025, seed_of(6))
    crease_scan = _noisy(rounded_wedge(20_000, radius=1e-4, seed=seed_of(7)), 0.0025, seed_of(8))
    round_band = np.hypot(output[:, 0] + 0.03, output[:, 1] + 0.03) < 0.031  # on the fillet's arc
    _, moved_fillet = project_to_creases(output, which, reference=fillet_scan)
    _, moved_crease = project_to_creases(output, which, reference=crease_scan)
    # suite 0.749; worst of 10 seeds x 1 and 2 threads 0.695
    check("crease scan: moved share on the arc", moved_crease[round_band].mean(), ">", 0.55)
    # suite 0.209; worst of 10 seeds x 1 and 2 threads 0.325
    check("fillet scan: moved share on the arc", moved_fillet[round_band].mean(), "<", 0.45)


def _profile_distance(pts: np.ndarray, radius: float) -> np.ndarray:
    """Distance across z to the exact profile of ``rounded_wedge(radius)``."""
    from scipy.spatial import cKDTree

    profile = rounded_wedge(200_000, radius, seed=9)[:, :2]
    return cKDTree(profile).query(pts[:, :2])[0]


def test_given_the_scan_of_a_fillet_the_output_goes_onto_that_fillet_not_onto_a_sharp_edge(monkeypatch, seed_of):
    """A fillet of 1.5% of the part looks like two faces at scan noise; the scan's
    fit gives its radius, and the output follows the round instead of cutting a
    false crease into it."""
    output = _noisy(rounded_wedge(20_000, radius=0.02, seed=seed_of(10)), 0.001, seed_of(11))  # G's rounding
    scan = _noisy(rounded_wedge(20_000, radius=0.015, seed=seed_of(12)), 0.0025, seed_of(13))
    out, moved = project_to_creases(output, np.ones(len(output), dtype=bool), reference=scan)
    band = np.hypot(output[:, 0] + 0.02, output[:, 1] + 0.02) < 0.03  # around the round
    # suite 0.589; worst of 10 seeds x 1 and 2 threads 0.589
    check("moved share around the round", moved[band].mean(), ">", 0.3)
    before, after = _profile_distance(output[band & moved], 0.015), _profile_distance(out[band & moved], 0.015)
    # suite 0.502; worst of 10 seeds x 1 and 2 threads 0.502
    check("median distance to the profile, after / before", np.median(after) / np.median(before), "<", 0.7)
    monkeypatch.setattr(creases, "FILLET_EVIDENCE", np.inf)
    sharp = project_to_creases(output, np.ones(len(output), dtype=bool), reference=scan)[0]
    on_false_edge = near_crease(out, 0.003) / max(near_crease(sharp, 0.003), 1)
    # suite 0.415; worst of 10 seeds x 1 and 2 threads 0.415
    check("points on the false edge, fillet model / two planes", on_false_edge, "<", 0.6)


def test_points_already_near_the_scans_fillet_keep_their_place_and_points_off_it_go_onto_it(seed_of):
    """Each point's fillet is fitted to its own neighbourhood, so projecting points that
    already lie on the round would only jitter them: within ``tolerance`` they stay."""
    scan = _noisy(rounded_wedge(20_000, radius=0.015, seed=seed_of(14)), 0.0025, seed_of(15))
    output = _noisy(rounded_wedge(20_000, radius=0.015, seed=seed_of(16)), 0.0003, seed_of(17))
    off = np.random.default_rng(seed_of(18)).random(len(output)) < 0.1
    centre = np.array([-0.015, -0.015])
    outward = output[:, :2] - centre
    on_arc = (outward[:, 0] > 0) & (outward[:, 1] > 0)  # the round's quarter
    output[off & on_arc, :2] += 0.01 * outward[off & on_arc] / np.linalg.norm(outward[off & on_arc], axis=1)[:, None]
    which = np.ones(len(output), dtype=bool)
    out, _ = project_to_creases(output, which, reference=scan, tolerance=0.0025)
    kept = on_arc & ~off
    still = np.mean(np.all(out[kept] == output[kept], axis=1))
    # suite 0.798; worst of 10 seeds 0.601
    check("on the round, within the tolerance: share left in place", still, ">", 0.4)
    before, after = _profile_distance(output[off & on_arc], 0.015), _profile_distance(out[off & on_arc], 0.015)
    # suite 0.150; worst of 10 seeds 0.519
    check(
        "thrown off the round: median distance to the profile, after / before",
        np.median(after) / np.median(before),
        "<",
        0.75,
    )
