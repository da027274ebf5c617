"""Tiles with halos: an operation on neighbourhoods gives every point what it gives on the whole cloud."""

import numpy as np

from harness.shapes import cube_distance, cube_surface
from selfsample.labels import estimate_normals
from selfsample.postfilter import bilateral_filter
from selfsample.tiles import map_tiles, tiles
from tests.engine.figures import check


def test_tile_cores_partition_the_cloud_and_come_first():
    pts = cube_surface(5000, noise=0.01, seed=0)
    seen = []
    for core, idx in tiles(pts, k=16, rings=1, tile_points=1200):
        assert len(np.unique(idx)) == len(idx) > core
        seen.append(idx[:core])
    assert np.array_equal(np.sort(np.concatenate(seen)), np.arange(len(pts)))
    assert len(seen) == 5


def test_a_one_ring_operation_tiled_equals_it_on_the_whole_cloud():
    pts = cube_surface(6000, noise=0.01, seed=1)
    whole = estimate_normals(pts, 16)
    tiled = map_tiles(pts, lambda t: estimate_normals(t, 16), k=16, rings=1, tile_points=1000)
    # PCA normals carry a sign of their own: compare directions.
    assert np.allclose(np.abs(np.sum(whole * tiled, axis=1)), 1.0, atol=1e-6)


def test_the_bilateral_filter_tile_by_tile_denoises_as_well_as_on_the_whole_cloud(monkeypatch, seed_of):
    # CGAL's projection takes up to k points of a sphere, in its own tree's
    # order, so even a shuffled cloud moves differently point by point
    # (median 5e-5 here); what must hold is the result's quality.
    pts = cube_surface(12000, noise=0.01, seed=seed_of(2))
    whole, _ = bilateral_filter(pts, 1)
    monkeypatch.setattr("selfsample.tiles.TILE_POINTS", 3000)
    reports = []
    tiled, normals = bilateral_filter(pts, 1, on_tile=lambda done, total: reports.append((done, total)))
    assert len(reports) == 4 and reports[-1] == (12000, 12000)
    d_in, d_whole, d_tiled = (cube_distance(p).mean() for p in (pts, whole, tiled))
    # suite 0.992; worst of 10 seeds x 1 and 2 threads 1
    check("mean distance, tiled / whole", d_tiled / d_whole, "<", 1.1)
    # suite 0.369; worst of 10 seeds x 1 and 2 threads 0.373
    check("mean distance, whole / input", d_whole / d_in, "<", 0.7)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
