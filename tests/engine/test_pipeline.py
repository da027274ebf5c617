"""End to end: the method works on a noisy cube in about a hundred iterations.

The cube has a known surface, so "better" is measured, not eyeballed:
distance of every output point to the true surface, and the share of
points that lie near the cube's 12 edges.
"""

import numpy as np
import pytest

from harness.shapes import cube_distance, cube_surface, near_edge_share
from selfsample.events import Stage, Step, StopReason
from selfsample.io import PointCloud
from selfsample.labels import label_points
from selfsample.params import JobParams, Mode
from selfsample.pipeline import consolidate, post_filter_output

NOISE = 0.02
# Enough to pass with a margin (at 120 on fp32 with SUBSET: mean distance 0.60x the input's
# in denoise mode, 2.8x the input's near-edge share in sharp mode, against the 0.9x and 1.3x
# asked).
TRAIN_ITERATIONS = 120
# A quarter of the cube (the default would be half): iterations cost half as much, and sharp
# mode's synthesis subsets (twice training's) then reach half the input, where a synthesis
# that drew a target first gave sources another share of sharp points than training's and the
# output lay 6.7x farther from the surface than the input.
SUBSET = 1024


@pytest.fixture(scope="module")
def noisy_cube() -> np.ndarray:
    return cube_surface(4000, noise=NOISE, seed=7)


def run(points: np.ndarray, mode: str, iterations: int, **overrides):
    events = []
    params = JobParams(
        mode=mode,
        max_iterations=iterations,
        min_iterations=iterations,
        points=len(points),
        seed=0,
        time_budget=3600,
        **overrides,
    )
    return consolidate(PointCloud(points, None), params, on_event=events.append), events


def test_denoise_brings_points_closer_to_the_true_surface(noisy_cube):
    result, events = run(noisy_cube, "denoise", TRAIN_ITERATIONS, subset_size=SUBSET)
    d_in, d_out = cube_distance(noisy_cube), cube_distance(result.points)
    assert d_out.mean() < 0.9 * d_in.mean()
    assert np.percentile(d_out, 95) < np.percentile(d_in, 95)
    assert result.stop_reason is StopReason.max_iterations
    stages = [e.stage for e in events]
    assert stages[0] is Stage.preparing and stages[-1] is Stage.done
    assert Stage.training in stages and Stage.synthesising in stages
    steps = [e.step for e in events if e.step is not None]
    order = [Step.outliers, Step.labels, Step.training, Step.synthesis, Step.post_filter, Step.orientation]
    assert [s for i, s in enumerate(steps) if i == 0 or steps[i - 1] is not s] == order
    for step in order:
        shares = [e.step_fraction for e in events if e.step is step]
        assert shares == sorted(shares) and shares[-1] == 1.0, (step, shares)


def test_sharp_mode_puts_more_points_on_edges_and_stays_on_the_surface(noisy_cube):
    # The mechanism at the lamp demo's strong bias (p_T 0.85): targets rich in
    # sharp points pull the output to the edges. The default's gentler 0.6 is
    # judged on the benchmark's learning curves (docs/method.md), where it concentrates
    # less and scores higher.
    result, _ = run(noisy_cube, "sharp", TRAIN_ITERATIONS, p_target=0.85, subset_size=SUBSET)
    assert result.balanced
    d_in, d_out = cube_distance(noisy_cube), cube_distance(result.points)
    assert d_out.mean() < d_in.mean()
    tol = 0.1
    assert near_edge_share(result.points, tol) > 1.3 * near_edge_share(noisy_cube, tol)


def test_bilateral_flat_smooths_the_faces_and_leaves_sharp_labelled_points_as_g_made_them():
    pts = cube_surface(6000, noise=0.02, seed=4)
    p = JobParams(mode="sharp", post_filter="bilateral_flat").resolved()
    out, normals = post_filter_output(pts, p)
    edges = label_points(pts, Mode.sharp, p.k)
    assert 0 < edges.sum() < len(pts)
    assert np.array_equal(out[edges], pts[edges])
    flat = ~edges
    assert cube_distance(out[flat]).mean() < 0.8 * cube_distance(pts[flat]).mean()
    assert normals is not None and normals.shape == pts.shape


def test_crease_filter_moves_the_sharp_labelled_points_onto_the_faces_and_keeps_the_flats_filtered():
    pts = cube_surface(6000, noise=0.02, seed=4)
    p = JobParams(mode="sharp").resolved()
    assert p.post_filter == "crease"  # sharp mode's default
    out, normals = post_filter_output(pts, p)
    flat_only, _ = post_filter_output(pts, p.model_copy(update={"post_filter": "bilateral_flat"}))
    edges = label_points(pts, Mode.sharp, p.k)
    assert np.array_equal(out[~edges], flat_only[~edges])
    assert cube_distance(out[edges]).mean() < 0.7 * cube_distance(pts[edges]).mean()
    assert normals is None  # moved points: the pipeline re-estimates them


def test_output_is_in_the_input_coordinates_and_units():
    """A scan 1000x larger and far from the origin comes back at its own scale."""
    pts = cube_surface(1500, noise=0.0, seed=3) * 1000.0 + np.array([5e4, -2e4, 300.0])
    # no post-filter: this pins the frame, and a bilateral pass on a clean
    # 1500-point cube moves corner points by a few percent of the side
    params = JobParams(mode="denoise", max_iterations=5, min_iterations=0, points=1000, post_filter="none")
    out = consolidate(PointCloud(pts, None), params).points
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    assert out.shape == (1000, 3)
    assert (out >= lo - 50).all() and (out <= hi + 50).all()


def test_include_input_appends_the_input_and_keeps_the_exact_count():
    pts = cube_surface(1000, seed=5)
    params = JobParams(mode="denoise", max_iterations=5, min_iterations=0, points=1800, include_input=True)
    out = consolidate(PointCloud(pts, None), params).points
    assert out.shape == (1800, 3)
    # 1000 input points + 800 synthesised ones: every input point is present.
    d = np.linalg.norm(pts[:, None, :] - out[None, :, :], axis=2).min(axis=1)
    assert (d < 1e-9).all()


def test_few_positives_fall_back_to_uniform_subsets():
    """A flat plane has (almost) no sharp points: the sampler cannot balance."""
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (1500, 2)), np.zeros(1500)]
    params = JobParams(mode="sharp", max_iterations=5, min_iterations=0, points=500)
    result = consolidate(PointCloud(plane, None), params)
    assert result.points.shape == (500, 3)


def test_outliers_of_the_input_are_removed_before_training_and_never_reach_the_output():
    rng = np.random.default_rng(1)
    cube = cube_surface(3000, noise=0.01, seed=11)
    strays = rng.uniform(-1.8, 1.8, (300, 3))
    strays = strays[np.abs(strays).max(axis=1) > 1.3]
    pts = np.vstack([cube, strays])
    common = dict(mode="denoise", max_iterations=20, min_iterations=0, points=3000, seed=0)
    kept = consolidate(PointCloud(pts, None), JobParams(**common))
    assert kept.outliers >= 0.7 * len(strays)  # the rest are within a few spacings of the cube
    assert (cube_distance(kept.points) > 0.2).mean() < 0.002
    assert kept.labels.shape == (len(pts),)
    raw = consolidate(PointCloud(pts, None), JobParams(**common, remove_outliers=False, post_filter="none"))
    assert raw.outliers == 0
    assert (cube_distance(raw.points) > 0.2).mean() > 0.02


def test_bilateral_post_filter_moves_the_output_onto_the_surface_and_orients_normals(noisy_cube):
    common = dict(mode="denoise", max_iterations=20, min_iterations=0, points=len(noisy_cube), seed=0)
    plain = consolidate(PointCloud(noisy_cube, None), JobParams(**common, post_filter="none"))
    filtered = consolidate(
        PointCloud(noisy_cube, None), JobParams(**common, post_filter="bilateral", post_filter_passes=2)
    )
    assert cube_distance(filtered.points).mean() < 0.8 * cube_distance(plain.points).mean()
    for result in (plain, filtered):  # every output's normals point out (selfsample/orient.py)
        assert (np.sum(result.normals * result.points, axis=1) > 0).mean() > 0.97


def test_even_density_output_is_more_evenly_dense_than_without():
    from selfsample.labels import density

    rng = np.random.default_rng(4)
    cube = cube_surface(30000, seed=12)
    cube = cube[rng.random(len(cube)) < np.where(cube[:, 0] > 0, 1.0, 0.15)]  # a sparse half
    common = dict(mode="sparse", max_iterations=10, min_iterations=0, points=4000, seed=0)

    def spread(points):
        d = density(points, 10)
        q25, q50, q75 = np.percentile(d, [25, 50, 75])
        return (q75 - q25) / q50

    even = consolidate(PointCloud(cube, None), JobParams(**common))
    plain = consolidate(PointCloud(cube, None), JobParams(**common, even_density=False))
    assert even.points.shape == plain.points.shape == (4000, 3)
    assert spread(even.points) < 0.8 * spread(plain.points)
