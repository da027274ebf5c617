"""The scan's sheets: filtered points held to the wall of the scan they came from."""

from __future__ import annotations

import numpy as np
import pytest

from selfsample import sheets
from selfsample.output import post_filter_output
from selfsample.params import JobParams
from selfsample.reference import Reference
from tests.engine.figures import check

SIGMA = 0.0025
#: Half the thickness of the walls below: 7.6 noise sigmas apart, the ribbed box's thick rib.
HALF = 0.0095


def _wall_pair(n: int, rng: np.random.Generator, half: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A noisy sample of a thin wall's two sides (x = -half and x = +half), and each point's side."""
    side = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    points = np.stack([side * half, rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n)], axis=1)
    return points + rng.normal(0, sigma, points.shape), side


def _rib_on_plate(n: int, rng: np.random.Generator, half: float, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A thin wall standing on a plate (the plate holds two thirds of the points, so the
    scan's noise width is the plate's), and each point's side (0 on the plate)."""
    n_wall = n // 3
    wall, side = _wall_pair(n_wall, rng, half, sigma)
    wall[:, 2] = np.abs(wall[:, 2]) + 0.02
    plate = np.stack([rng.uniform(-0.4, 0.4, n - n_wall), rng.uniform(-0.2, 0.2, n - n_wall), np.zeros(n - n_wall)], 1)
    plate += rng.normal(0, sigma, plate.shape)
    return np.concatenate([wall, plate]), np.concatenate([side, np.zeros(n - n_wall)])


def test_points_averaged_onto_a_thin_walls_midline_go_back_onto_their_own_side(seed_of):
    rng = np.random.default_rng(seed_of(0))
    scan, _ = _wall_pair(4_000, rng, HALF, SIGMA)
    raw, side = _wall_pair(2_000, rng, HALF, SIGMA)
    collapsed = raw.copy()
    collapsed[:, 0] = 0.0  # a filter that averaged both sides
    held = sheets.held_to_sheets(raw, collapsed, scan, SIGMA)
    # suite 0.9965; worst of 10 seeds x 1 and 2 threads 0.994
    check("share back on its own side", np.mean(np.sign(held[:, 0]) == side), ">", 0.98)
    # the raw points' own: 0.8 (the mean of |N(0, 1)|); suite 0.621; worst of 10 seeds x 1 and 2 threads 0.640
    check("mean distance to its side / sigma", np.mean(np.abs(held[:, 0] - side * HALF)) / SIGMA, "<", 0.75)


def test_filtered_points_left_on_their_sheet_are_mostly_kept_as_filtered(seed_of):
    """The projection is noisier than a filter that kept the walls apart: it replaces
    only the points the two disagree on by more than the guard's allowance."""
    rng = np.random.default_rng(seed_of(1))
    scan, _ = _wall_pair(4_000, rng, HALF, SIGMA)
    raw, side = _wall_pair(2_000, rng, HALF, SIGMA)
    filtered = raw.copy()
    filtered[:, 0] = side * HALF + 0.3 * (raw[:, 0] - side * HALF)  # a filter that kept the walls apart
    held = sheets.held_to_sheets(raw, filtered, scan, SIGMA)
    # suite 0.121; worst of 10 seeds x 1 and 2 threads 0.136
    check("replaced share", np.mean(np.any(held != filtered, axis=1)), "<", 0.2)


def test_the_projection_keeps_each_face_of_a_crease_to_itself(seed_of):
    """Across a sharp edge the other face's planes disagree in normal: they do not
    pull a point of one face towards the bisector."""
    rng = np.random.default_rng(seed_of(2))
    u, w = rng.uniform(-0.2, 0.2, 20_000), rng.uniform(0, 0.2, 20_000)
    on_top = rng.random(20_000) < 0.5
    scan = np.where(on_top[:, None], np.stack([u, w, 0 * u], 1), np.stack([u, 0 * u, w], 1))
    scan += rng.normal(0, SIGMA, scan.shape)
    near = np.stack([np.linspace(-0.15, 0.15, 300), np.full(300, 0.01), np.full(300, 1.5 * SIGMA)], axis=1)
    moved = sheets.onto_sheets(near, scan, Reference(scan).normals(), SIGMA)
    # from 1.5; suite 0.498; worst of 10 seeds x 1 and 2 threads 0.653
    check("mean height over the top face / sigma", np.mean(np.abs(moved[:, 2])) / SIGMA, "<", 0.8)
    # suite 0.19; worst of 10 seeds x 1 and 2 threads 0.33
    check("mean shift towards the other face / sigma", np.mean(np.abs(moved[:, 1] - near[:, 1])) / SIGMA, "<", 0.45)


@pytest.mark.parametrize("mode", ["sharp", "denoise"])
def test_post_filter_keeps_a_rib_narrowed_by_the_network_at_its_true_width(seed_of, mode):
    """The post-filter (sharp and denoise modes) on a rib whose two sides G placed too
    close together: the bilateral filter averages them into one sheet; given the scan,
    they go back onto the scan's two sides."""
    rng = np.random.default_rng(seed_of(3))
    scan, _ = _rib_on_plate(12_000, rng, HALF, SIGMA)
    output, side = _rib_on_plate(24_000, rng, 0.5 * HALF, 0.5 * SIGMA)
    params = JobParams(mode=mode).resolved()
    alone, _ = post_filter_output(output, params)
    held, _ = post_filter_output(output, params, scan)
    wall = (side != 0) & (output[:, 2] > 0.05) & (output[:, 2] < 0.17) & (np.abs(output[:, 1]) < 0.17)
    width = [np.median(np.abs(p[wall, 0])) / HALF for p in (alone, held)]
    # suite 0.494; worst of 10 seeds x 1 and 2 threads 0.502
    check("without the scan: median half-width / the rib's", width[0], "<", 0.6)
    # suite 0.915; worst of 10 seeds x 1 and 2 threads 0.903
    check("with the scan: median half-width / the rib's", width[1], ">", 0.85)
