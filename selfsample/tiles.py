"""Spatial tiles with halos: a neighbourhood operation over a large cloud, a tile at a time.

Why: the post-filter (CGAL's jet normals, orientation tree and bilateral
projection) holds a whole cloud's neighbourhoods and search structures at
once, several kilobytes a point, and reports nothing until it is done. On
a tile -- a run of points in kd-tree leaf order, so spatially compact --
plus a halo of the points its neighbourhoods reach, the same operation
gives the tile's own points the same neighbours as on the whole cloud,
with memory bounded by the tile and a progress report after each one.

A halo is grown in rings: the ``k`` nearest points of the tile, then of
that ring, and so on. An operation that looks ``rings`` neighbourhoods of
``k`` deep (a normal fit, then a projection over neighbours' normals) sees
exactly what it would see on the whole cloud.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from scipy.spatial import cKDTree

from selfsample.labels import spatial_order

#: Points per tile's core: big enough that the halo is a small share, small
#: enough that a tile's working set stays in the hundreds of megabytes.
TILE_POINTS = 200_000
#: Neighbour queries per call while growing a halo.
QUERY_CHUNK = 65_536


def tiles(points: np.ndarray, k: int, rings: int, tile_points: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (core size c, indices): a tile's ``c`` core points first, then its halo.

    The cores partition the cloud. Clouds of at most ``tile_points``
    (default :data:`TILE_POINTS`) are one tile without a halo.
    """
    tile_points = tile_points or TILE_POINTS
    n = len(points)
    if n <= tile_points:
        yield n, np.arange(n)
        return
    order = spatial_order(points)
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    k = min(k, n)
    for start in range(0, n, tile_points):
        core = order[start : start + tile_points]
        member = np.zeros(n, dtype=bool)
        member[core] = True
        ring = core
        for _ in range(rings):
            ring = _new_neighbours(tree, points, ring, k, member)
            if len(ring) == 0:
                break
        halo = np.flatnonzero(member)
        halo = halo[~np.isin(halo, core, assume_unique=True)]
        yield len(core), np.concatenate([core, halo])


def _new_neighbours(tree: cKDTree, points: np.ndarray, ring: np.ndarray, k: int, member: np.ndarray) -> np.ndarray:
    """Neighbours of ``ring`` not yet in ``member`` (which gains them)."""
    found = []
    for start in range(0, len(ring), QUERY_CHUNK):
        idx = tree.query(points[ring[start : start + QUERY_CHUNK]], k=k, workers=-1)[1]
        idx = np.unique(idx)
        idx = idx[~member[idx]]
        member[idx] = True
        found.append(idx)
    return np.unique(np.concatenate(found)) if found else np.empty(0, dtype=np.intp)


def map_tiles(
    points: np.ndarray,
    operation: Callable[[np.ndarray], np.ndarray],
    k: int,
    rings: int,
    *,
    tile_points: int | None = None,
    on_tile: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """(N, 3) points -> (N, D) ``operation``'s rows, computed tile by tile.

    ``operation`` maps (M, 3) points to (M, D) rows in the same order; each
    point's row comes from the tile whose core holds it. ``on_tile(done,
    total)`` counts points.
    """
    n = len(points)
    out: np.ndarray | None = None
    done = 0
    for core, idx in tiles(points, k, rings, tile_points):
        rows = operation(points[idx])
        if out is None:
            out = np.empty((n, *rows.shape[1:]), dtype=rows.dtype)
        out[idx[:core]] = rows[:core]
        done += core
        if on_tile is not None:
            on_tile(done, n)
    assert out is not None or n == 0
    return out if out is not None else np.empty((0, 3))
