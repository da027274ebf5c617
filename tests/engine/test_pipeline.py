"""End to end: the method works on a noisy cube in about a hundred iterations.

The cube has a known surface, so "better" is measured, not eyeballed:
distance of every output point to the true surface, and the share of
points that lie near the cube's 12 edges.
"""

from typing import Any

import numpy as np

from harness.shapes import cube_distance, cube_surface, near_edge_share
from selfsample.events import Stage, Step, StopReason
from selfsample.io import PointCloud
from selfsample.labels import label_points
from selfsample.params import JobParams, Mode
from selfsample.pipeline import consolidate, post_filter_output
from tests.engine.figures import check

NOISE = 0.02
# Enough for the margins noted at the bounds below.
TRAIN_ITERATIONS = 120
# A quarter of the cube (the default would be half): iterations cost half as much, and sharp
# mode's synthesis subsets (twice training's) then reach half the input, where a synthesis
# that drew a target first gave sources another share of sharp points than training's and the
# output lay 6.7x farther from the surface than the input.
SUBSET = 1024


# What each quality test asks, as (comparison, bound) per measured figure. Beside each:
# the test's own value (seed 0, one thread), then the worst of 10 seeds (other shapes and
# training seeds) at 1 and at 2 torch threads, from `python -m tests.engine.margins` on a
# CPU with bf16 autocast (training then runs under it: `selfsample.pipeline.CPU_BF16`).
Bounds = dict[str, tuple[str, float]]
# mean 0.438, worst 0.456; p95 0.481, worst 0.511
DENOISE: Bounds = {"mean": ("<", 0.9), "p95": ("<", 1.0)}
# mean 0.502, worst 0.556; edge share 2.72, worst 2.65
SHARP: Bounds = {"mean": ("<", 1.0), "edge_share": (">", 1.3)}
# no training, so threads and bf16 change nothing: flat 0.303, worst 0.326; crease 0.606,
# worst 0.736 (4 of the 10 noisy cubes score above 0.7)
POST_FILTERS: Bounds = {"flat": ("<", 0.8), "crease": ("<", 0.85)}
# removed 0.81, worst 0.78; far kept 0, worst 0.0063 (a stray within a few spacings of the
# cube survives and the output follows it); far raw 0.057, worst 0.049
OUTLIERS: Bounds = {"removed": (">=", 0.7), "far_kept": ("<", 0.015), "far_raw": (">", 0.02)}
# mean 0.524, worst 0.573; outward 0.999, worst 0.994
BILATERAL: Bounds = {"mean": ("<", 0.8), "outward": (">", 0.97)}
# spread 0.391, worst 0.436
EVEN_DENSITY: Bounds = {"spread": ("<", 0.8)}


def within(measured: dict[str, float], bounds: Bounds) -> None:
    for name, (op, bound) in bounds.items():
        check(name, measured[name], op, bound)


def run(points: np.ndarray, mode: str, iterations: int, seed: int = 0, **overrides: Any) -> tuple[Any, list[Any]]:
    events: list[Any] = []
    params = JobParams(
        mode=mode,
        max_iterations=iterations,
        min_iterations=iterations,
        points=len(points),
        seed=seed,
        time_budget=3600,
        **overrides,
    )
    return consolidate(PointCloud(points, None), params, on_event=events.append), events


def denoise_on_the_cube(seed: int = 0) -> tuple[dict[str, float], Any, list[Any]]:
    """Mean and 95th-percentile distance to the cube, output over input."""
    cube = cube_surface(4000, noise=NOISE, seed=7 + seed)
    result, events = run(cube, "denoise", TRAIN_ITERATIONS, seed=seed, subset_size=SUBSET)
    d_in, d_out = cube_distance(cube), cube_distance(result.points)
    ratios = {"mean": d_out.mean() / d_in.mean(), "p95": np.percentile(d_out, 95) / np.percentile(d_in, 95)}
    return ratios, result, events


def test_denoise_brings_points_closer_to_the_true_surface():
    ratios, result, events = denoise_on_the_cube()
    within(ratios, DENOISE)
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


def sharp_on_the_cube(seed: int = 0) -> tuple[dict[str, float], Any]:
    """Mean distance to the cube and the share of points near its edges, output over input.

    The mechanism at the lamp demo's strong bias (p_T 0.85): targets rich in
    sharp points pull the output to the edges. The default's gentler 0.6 is
    judged on the benchmark's learning curves (docs/method.md), where it
    concentrates less and scores higher."""
    cube = cube_surface(4000, noise=NOISE, seed=7 + seed)
    result, _ = run(cube, "sharp", TRAIN_ITERATIONS, seed=seed, p_target=0.85, subset_size=SUBSET)
    ratios = {
        "mean": cube_distance(result.points).mean() / cube_distance(cube).mean(),
        "edge_share": near_edge_share(result.points, 0.1) / near_edge_share(cube, 0.1),
    }
    return ratios, result


def test_sharp_mode_puts_more_points_on_edges_and_stays_on_the_surface():
    ratios, result = sharp_on_the_cube()
    assert result.balanced
    within(ratios, SHARP)


def post_filters_on_the_cube(seed: int = 0) -> dict[str, float]:
    """Mean distance to the cube after sharp mode's post-filters, over the input's: of
    the flat-labelled points under ``bilateral_flat``, of the sharp-labelled ones under
    ``crease`` (no training: the filters alone, on a noisy cube)."""
    pts = cube_surface(6000, noise=0.02, seed=4 + seed)
    p = JobParams(mode="sharp").resolved()
    assert p.post_filter == "crease"  # sharp mode's default
    creased, normals = post_filter_output(pts, p)
    assert normals is None  # moved points: the pipeline re-estimates them
    flat_only, flat_normals = post_filter_output(pts, p.model_copy(update={"post_filter": "bilateral_flat"}))
    assert flat_normals is not None and flat_normals.shape == pts.shape
    edges = label_points(pts, Mode.sharp, p.k)
    assert 0 < edges.sum() < len(pts)
    assert np.array_equal(flat_only[edges], pts[edges])  # bilateral_flat leaves sharp points as g made them
    assert np.array_equal(creased[~edges], flat_only[~edges])  # crease filters the flats the same way
    d_in = cube_distance(pts)
    return {
        "flat": cube_distance(flat_only[~edges]).mean() / d_in[~edges].mean(),
        "crease": cube_distance(creased[edges]).mean() / d_in[edges].mean(),
    }


def test_bilateral_flat_smooths_the_faces_and_the_crease_filter_moves_sharp_points_onto_the_faces():
    within(post_filters_on_the_cube(), POST_FILTERS)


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


def outliers_around_the_cube(seed: int = 0) -> dict[str, float]:
    """Share of the strays removed, and the share of output points far (0.2) off the
    cube with outlier removal and without it."""
    rng = np.random.default_rng(1 + seed)
    cube = cube_surface(3000, noise=0.01, seed=11 + seed)
    strays = rng.uniform(-1.8, 1.8, (300, 3))
    strays = strays[np.abs(strays).max(axis=1) > 1.3]
    pts = np.vstack([cube, strays])
    common = dict(mode="denoise", max_iterations=20, min_iterations=0, points=3000, seed=seed)
    kept = consolidate(PointCloud(pts, None), JobParams(**common))
    assert kept.labels.shape == (len(pts),)
    raw = consolidate(PointCloud(pts, None), JobParams(**common, remove_outliers=False, post_filter="none"))
    assert raw.outliers == 0
    return {
        "removed": kept.outliers / len(strays),
        "far_kept": float((cube_distance(kept.points) > 0.2).mean()),
        "far_raw": float((cube_distance(raw.points) > 0.2).mean()),
    }


def test_outliers_of_the_input_are_removed_before_training_and_never_reach_the_output():
    within(outliers_around_the_cube(), OUTLIERS)


def bilateral_post_filter_on_the_cube(seed: int = 0) -> dict[str, float]:
    """Mean distance to the cube with two bilateral passes over that without, and the
    smaller share of outward normals of the two outputs."""
    cube = cube_surface(4000, noise=NOISE, seed=7 + seed)
    common = dict(mode="denoise", max_iterations=20, min_iterations=0, points=len(cube), seed=seed)
    plain = consolidate(PointCloud(cube, None), JobParams(**common, post_filter="none"))
    filtered = consolidate(PointCloud(cube, None), JobParams(**common, post_filter="bilateral", post_filter_passes=2))
    outward = [float((np.sum(r.normals * r.points, axis=1) > 0).mean()) for r in (plain, filtered)]
    return {"mean": cube_distance(filtered.points).mean() / cube_distance(plain.points).mean(), "outward": min(outward)}


def test_bilateral_post_filter_moves_the_output_onto_the_surface_and_orients_normals():
    within(bilateral_post_filter_on_the_cube(), BILATERAL)


def even_density_spread(seed: int = 0) -> float:
    """Density spread (interquartile range over median, of 10-neighbour density) of
    sparse mode's output with ``even_density`` over that without, on a cube with one sparse half."""
    from selfsample.labels import density

    rng = np.random.default_rng(4 + seed)
    cube = cube_surface(30000, seed=12 + seed)
    cube = cube[rng.random(len(cube)) < np.where(cube[:, 0] > 0, 1.0, 0.15)]  # a sparse half
    common = dict(mode="sparse", max_iterations=10, min_iterations=0, points=4000, seed=seed)

    def spread(points: np.ndarray) -> float:
        q25, q50, q75 = np.percentile(density(points, 10), [25, 50, 75])
        return float((q75 - q25) / q50)

    even = consolidate(PointCloud(cube, None), JobParams(**common))
    plain = consolidate(PointCloud(cube, None), JobParams(**common, even_density=False))
    assert even.points.shape == plain.points.shape == (4000, 3)
    return spread(even.points) / spread(plain.points)


def test_even_density_output_is_more_evenly_dense_than_without():
    within({"spread": even_density_spread()}, EVEN_DENSITY)
