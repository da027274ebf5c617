"""One preview sample (worker.preview) for the worker's stored previews and the API's preview route."""

from __future__ import annotations

import numpy as np
import plyfile

from service.routes import preview as preview_route
from worker.preview import subsample, write_preview


def test_the_api_route_samples_with_the_workers_function():
    assert preview_route.subsample is subsample


def test_subsample_is_seeded_bounded_distinct_and_in_file_order():
    keep = subsample(1000, 100)
    assert len(keep) == 100 == len(np.unique(keep)) and np.all(np.diff(keep) > 0)
    assert np.array_equal(keep, subsample(1000, 100))
    assert np.array_equal(subsample(10, 100), np.arange(10))


def test_write_preview_keeps_the_sampled_points_with_their_labels(tmp_path):
    points = np.random.default_rng(1).random((300, 3))
    labels = np.arange(300) % 3 == 0
    write_preview(tmp_path / "p.ply", points, labels, limit=50)
    vertex = plyfile.PlyData.read(str(tmp_path / "p.ply"))["vertex"].data
    keep = subsample(300, 50)
    got = np.column_stack([vertex["x"], vertex["y"], vertex["z"]])
    assert np.allclose(got, points[keep], atol=1e-6)
    assert np.array_equal(vertex["label"].astype(bool), labels[keep])


def test_write_preview_without_labels_writes_no_label_property(tmp_path):
    write_preview(tmp_path / "p.ply", np.random.default_rng(2).random((20, 3)), None)
    vertex = plyfile.PlyData.read(str(tmp_path / "p.ply"))["vertex"].data
    assert len(vertex) == 20 and "label" not in vertex.dtype.names
