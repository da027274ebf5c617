"""Edge-aware bilateral filtering of the consolidated cloud: the paper's last step.

The paper measures its sharp-region normals (Table 2) after applying
bilateral filtering to the consolidated output; the learned part
redistributes points (towards edges, into sparse regions, onto the surface
under the noise) and a bilateral projection then removes the residual
jitter of the synthesised points. Near sharp edges it projects onto a
slightly rounded surface (measured: fewer edge samples covered), which is
why sharp mode leaves it off by default (:mod:`selfsample.params`). This module
is that step, through CGAL's ``bilateral_smooth_point_set`` (Huang et al.
2013, the implementation the benchmark's baselines use), preceded by
CGAL's jet normals oriented over a minimum spanning tree, which it needs.

It also returns the normals CGAL computed and oriented, so a filtered
result carries consistently oriented normals (within a tile: a large cloud
is filtered tile by tile, :mod:`selfsample.tiles`, and its normals are
oriented again downstream).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from selfsample import tiles as tiling

#: Neighbours of the jet normal fit and of the orientation tree (CGAL's examples).
NORMAL_K = 24
#: Neighbours of each bilateral projection (CGAL's example).
BILATERAL_K = 60
#: Normals further apart than this (degrees) are treated as two sides of an edge.
SHARPNESS_ANGLE = 25.0


def bilateral_filter(
    points: np.ndarray, passes: int, on_tile: Callable[[int, int], None] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points -> (N, 3) filtered points and (N, 3) unit normals.

    The order and the number of points are kept. ``passes`` = 0 still
    estimates the normals. A tile's halo reaches one projection
    neighbourhood per pass and two more for the normals its neighbours
    need, so a tile's rim sees what the whole cloud would show it.
    """
    if passes < 0:
        raise ValueError("passes must not be negative")
    rows = tiling.map_tiles(
        np.ascontiguousarray(points, dtype=np.float64),
        lambda tile: np.hstack(_filter_cloud(tile, passes)),
        BILATERAL_K,
        passes + 2,
        on_tile=on_tile,
    )
    return rows[:, :3], rows[:, 3:]


def _filter_cloud(pts: np.ndarray, passes: int) -> tuple[np.ndarray, np.ndarray]:
    """CGAL's normals, orientation and ``passes`` bilateral projections on
    one cloud. CGAL sizes its projection's sphere from the cloud it is
    given (a tile's from the tile) and takes up to k points of it in its
    own tree's order, so a point's result depends a little on what else
    the cloud holds: even a shuffled cloud moves differently point by point."""
    from CGAL import CGAL_Point_set_processing_3 as psp
    from CGAL.CGAL_Point_set_3 import Point_set_3

    if len(pts) <= NORMAL_K:
        return pts.copy(), np.zeros_like(pts)
    ps = Point_set_3()
    ps.insert_range(pts.ravel())
    ps.add_normal_map()
    # The orientation tree moves the points it cannot orient to the end of
    # the set: each row carries its input position, to be put back there.
    position = ps.add_int_map("position")
    for i in range(len(pts)):
        position.set(i, i)
    psp.jet_estimate_normals(ps, NORMAL_K)
    psp.mst_orient_normals(ps, NORMAL_K)  # marks unorientable points removed ...
    ps.cancel_removals()  # ... which keep their (unoriented) normal here
    for _ in range(passes):
        psp.bilateral_smooth_point_set(ps, BILATERAL_K, 0.0, SHARPNESS_ANGLE)
    order = np.array([position.get(i) for i in ps.indices()], dtype=np.int64)
    out = np.empty_like(pts)
    normals = np.empty_like(pts)
    out[order] = np.array([(p.x(), p.y(), p.z()) for p in ps.points()], dtype=np.float64).reshape(-1, 3)
    normals[order] = np.array([(n.x(), n.y(), n.z()) for n in ps.normals()], dtype=np.float64).reshape(-1, 3)
    # A projection CGAL could not weigh comes back as NaN: that point keeps
    # its place (and no normal) rather than poisoning every later step.
    bad = ~(np.isfinite(out).all(axis=1) & np.isfinite(normals).all(axis=1))
    out[bad], normals[bad] = pts[bad], 0.0
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return out, normals / np.maximum(norm, 1e-12)
