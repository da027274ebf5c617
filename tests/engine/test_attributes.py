"""Attributes of the input on every output point (selfsample/attributes.py)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from harness.shapes import cube_surface
from selfsample.attributes import NEIGHBOURS, transfer
from selfsample.io import PointCloud
from selfsample.params import JobParams
from selfsample.pipeline import consolidate
from tests.engine.figures import check

RED, BLUE = (255, 0, 0), (0, 0, 255)


def two_faces(n: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on two faces of a unit edge (x = 1 and y = 1, meeting at 90 degrees), and their normals."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 1, n), rng.uniform(-1, 1, n)
    on_x = rng.random(n) < 0.5
    points = np.where(on_x[:, None], np.c_[np.ones(n), 1 - u, v], np.c_[1 - u, np.ones(n), v])
    normals = np.where(on_x[:, None], [1.0, 0, 0], [0, 1.0, 0])
    return points, normals


def colours_of(points: np.ndarray) -> dict[str, np.ndarray]:
    """Red on the x = 1 face, blue on the y = 1 face."""
    red = points[:, 0] > points[:, 1]
    rgb = np.where(red[:, None], RED, BLUE).astype(np.uint8)
    return {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]}


def test_a_point_beside_a_crease_takes_its_own_faces_colour_never_a_blend_with_the_other():
    source, source_normals = two_faces()
    target, target_normals = two_faces(2000, seed=1)
    got = transfer(source, colours_of(source), target, target_normals, source_normals)  # a scan with normals
    expected = colours_of(target)
    for name in ("red", "green", "blue"):
        assert np.array_equal(got[name], expected[name]), name


def test_without_the_scans_normals_a_crease_still_blends_a_fraction_of_what_a_plain_mean_would(seed_of):
    """PCA normals lean within a spacing or two of the edge, so a few points there
    blend; a plain inverse-distance mean blends most of them."""
    source, _ = two_faces(seed=seed_of(0))
    target, target_normals = two_faces(2000, seed=seed_of(1))
    near_edge = np.maximum(1 - target[:, 0], 1 - target[:, 1]) < 0.06
    expected = colours_of(target)["red"][near_edge].astype(float)
    got = transfer(source, colours_of(source), target, target_normals)["red"][near_edge]
    dist, idx = cKDTree(source).query(target[near_edge], k=NEIGHBOURS)
    weights = 1 / dist**2
    plain = (weights * colours_of(source)["red"][idx]).sum(axis=1) / weights.sum(axis=1)
    # suite 116; worst of 10 seeds x 1 and 2 threads 106
    check("points near the edge", near_edge.sum(), ">", 80)
    # suite 0.0984; worst of 10 seeds x 1 and 2 threads 0.234
    check(
        "colour error near the edge, ours / plain mean",
        np.abs(got - expected).mean() / np.abs(plain - expected).mean(),
        "<",
        0.35,
    )


def test_codes_are_copied_from_a_neighbour_and_measurements_are_blended(seed_of):
    rng = np.random.default_rng(seed_of(2))
    source = np.c_[rng.uniform(-1, 1, (5000, 2)), np.zeros(5000)]
    target = np.c_[rng.uniform(-0.9, 0.9, (1000, 2)), np.zeros(1000)]
    normals = np.tile([0, 0, 1.0], (5000, 1))
    fields = {
        "classification": np.where(source[:, 0] > 0, 2, 6).astype(np.uint8),  # a code: 4 would be another class
        "intensity": ((source[:, 0] + 1) * 1000).astype(np.uint16),  # a measurement
        "height": source[:, 1].astype(np.float32),  # any float field
    }
    got = transfer(source, fields, target, normals[:1000], normals)
    assert set(np.unique(got["classification"])) <= {2, 6}
    # suite 25.4; worst of 10 seeds x 1 and 2 threads 30.8
    check("largest intensity error", np.abs(got["intensity"].astype(float) - (target[:, 0] + 1) * 1000).max(), "<", 60)
    # suite 0.0229; worst of 10 seeds x 1 and 2 threads 0.0331
    check("largest height error", np.abs(got["height"] - target[:, 1]).max(), "<", 0.05)
    assert got["classification"].dtype == np.uint8 and got["intensity"].dtype == np.uint16


def test_the_consolidated_cloud_carries_the_inputs_colours(seed_of):
    cube = cube_surface(3000, noise=0.01, seed=seed_of(3))
    rgb = np.where((cube[:, 0] > 0)[:, None], RED, BLUE).astype(np.uint8)  # the x > 0 half is red
    attributes = {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]}
    params = JobParams(mode="denoise", max_iterations=5, min_iterations=0, points=4000, seed=seed_of(0))
    result = consolidate(PointCloud(cube, None, attributes=attributes), params)
    assert set(result.attributes) == {"red", "green", "blue"}
    assert all(values.shape == (4000,) and values.dtype == np.uint8 for values in result.attributes.values())
    red_half, blue_half = result.points[:, 0] > 0.2, result.points[:, 0] < -0.2  # clear of the boundary
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("red half: share red", (result.attributes["red"][red_half] == 255).mean(), ">", 0.98)
    # suite 1; worst of 10 seeds x 1 and 2 threads 1
    check("blue half: share blue", (result.attributes["blue"][blue_half] == 255).mean(), ">", 0.98)
