"""The CGAL baselines do what the harness relies on (skipped without CGAL)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from benchmarks.quality import baselines
from benchmarks.quality import metrics as m
from benchmarks.quality.cases import Case
from benchmarks.quality.methods import METHODS, RunSettings

pytestmark = pytest.mark.skipif(baselines.cgal_missing() is not None, reason=str(baselines.cgal_missing()))


@pytest.fixture(scope="module")
def noisy_box():
    mesh = trimesh.creation.box(extents=(1.0, 0.8, 0.6))
    pts, _ = trimesh.sample.sample_surface(mesh, 3000, seed=0)
    return mesh, pts + np.random.default_rng(0).normal(0, 0.01, pts.shape)


def test_points_round_trip_through_a_cgal_point_set(noisy_box):
    _, pts = noisy_box
    assert np.array_equal(baselines.from_point_set(baselines.to_point_set(pts)), pts)


@pytest.mark.parametrize("name", ["jet", "bilateral", "wlop"])
def test_smoothers_bring_noisy_points_closer_to_the_surface(noisy_box, name):
    mesh, pts = noisy_box
    out = getattr(baselines, name)(pts, outliers=False)
    index = m.SurfaceIndex(mesh, samples=20_000)
    assert 0.9 * len(pts) <= len(out) <= len(pts)
    assert index.distance(out).mean() < index.distance(pts).mean()


def test_ear_returns_the_total_it_was_asked_for(noisy_box):
    _, pts = noisy_box
    assert len(baselines.ear(pts, 4500, outliers=False)) == 4500


def test_outlier_removal_drops_far_points_and_keeps_the_surface(noisy_box):
    _, pts = noisy_box
    far = np.random.default_rng(1).uniform(2.0, 3.0, (30, 3))
    ps = baselines.to_point_set(np.vstack([pts, far]))
    baselines.remove_outliers(ps)
    kept = baselines.from_point_set(ps)
    assert not np.any(np.all(kept >= 2.0, axis=1))
    assert len(kept) > 0.95 * len(pts)


def test_ear_is_not_run_on_denoise_cases():
    case = Case(
        name="d",
        kind="denoise",
        mode="denoise",
        points=np.zeros((10, 3)),
        mesh=None,
        noise_sigma=0.0,
        has_outliers=False,
        target_points=10,
        description="",
        seed=0,
    )
    assert "not run on denoise" in METHODS["ear"].skip_reason(case)
    assert METHODS["input"].run(case, RunSettings()).points.shape == (10, 3)
