"""The benchmark's cases are what the README says they are."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.quality import cases
from benchmarks.quality import metrics as m
from benchmarks.quality.evaluate import build_truth


def test_cases_are_the_same_on_every_build(shared_data):
    a, b = cases.build_case("sharp", shared_data), cases.build_case("sharp", shared_data)
    assert np.array_equal(a.points, b.points)


def test_cases_live_in_the_unit_diagonal_frame(shared_data):
    case = cases.build_case("denoise-0.5", shared_data)
    assert np.linalg.norm(case.mesh.extents) == pytest.approx(1.0)
    assert np.allclose(case.mesh.bounds.mean(axis=0), 0.0, atol=1e-12)


def test_sharp_case_has_its_noise_and_about_two_percent_outliers(shared_data):
    case = cases.build_case("sharp", shared_data)
    assert case.n == cases.CASE_POINTS
    dist = m.SurfaceIndex(case.mesh).distance(case.points)
    inliers = dist[dist < 5 * case.noise_sigma]
    # |N(0, sigma)| along the normal has median 0.674 sigma (a little less near edges)
    assert np.median(inliers) == pytest.approx(0.674 * case.noise_sigma, rel=0.15)
    assert 0.01 < np.mean(dist > 5 * case.noise_sigma) < 0.025


def test_sparse_case_density_falls_about_tenfold_along_its_axis(shared_data):
    case = cases.build_case("sparse", shared_data)
    axis = int(np.argmax(case.mesh.extents))
    coord = case.points[:, axis]
    lo, hi = np.percentile(coord, [10, 90])
    dens = m.knn_density(case.points, k=10)
    ratio = np.median(dens[coord >= hi]) / np.median(dens[coord <= lo])
    assert 6 < ratio < 15


def test_fandisk_truth_has_sharp_edges_and_a_sharp_region(shared_data):
    truth = build_truth(cases.build_case("sharp", shared_data))
    assert len(truth.edge_samples) > 500
    assert 500 < len(truth.sharp_query) < cases.CASE_POINTS / 2
    assert np.allclose(np.linalg.norm(truth.sharp_normals, axis=1), 1.0)


def test_the_held_out_blocks_case_needs_no_data_and_has_creases_and_outliers(tmp_path):
    a, b = cases.build_case("blocks", tmp_path), cases.build_case("blocks", tmp_path)
    assert np.array_equal(a.points, b.points) and a.n == cases.CASE_POINTS
    assert np.linalg.norm(a.mesh.extents) == pytest.approx(1.0)
    truth = build_truth(a)
    assert len(truth.edge_samples) > 1000
    dist = truth.surface.distance(a.points)
    assert 0.01 < np.mean(dist > 5 * a.noise_sigma) < 0.025


def test_a_missing_data_folder_is_reported_not_crashed_on(tmp_path):
    with pytest.raises(cases.DataMissing, match="absent"):
        cases.build_case("sharp", tmp_path)


def test_unknown_case_names_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown case"):
        cases.build_case("nope", tmp_path)
