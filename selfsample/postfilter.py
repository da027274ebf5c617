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
result carries consistently oriented normals.
"""

from __future__ import annotations

import numpy as np

#: Neighbours of the jet normal fit and of the orientation tree (CGAL's examples).
NORMAL_K = 24
#: Neighbours of each bilateral projection (CGAL's example).
BILATERAL_K = 60
#: Normals further apart than this (degrees) are treated as two sides of an edge.
SHARPNESS_ANGLE = 25.0


def bilateral_filter(points: np.ndarray, passes: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points -> (N, 3) filtered points and (N, 3) oriented unit normals.

    The order and the number of points are kept. ``passes`` = 0 still
    estimates the normals.
    """
    from CGAL import CGAL_Point_set_processing_3 as psp
    from CGAL.CGAL_Point_set_3 import Point_set_3

    if passes < 0:
        raise ValueError("passes must not be negative")
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if len(pts) <= NORMAL_K:
        return pts.copy(), np.zeros_like(pts)
    ps = Point_set_3()
    ps.insert_range(pts.ravel())
    ps.add_normal_map()
    psp.jet_estimate_normals(ps, NORMAL_K)
    psp.mst_orient_normals(ps, NORMAL_K)  # marks unorientable points removed ...
    ps.cancel_removals()  # ... which keep their (unoriented) normal here
    for _ in range(passes):
        psp.bilateral_smooth_point_set(ps, BILATERAL_K, 0.0, SHARPNESS_ANGLE)
    out = np.array([(p.x(), p.y(), p.z()) for p in ps.points()], dtype=np.float64).reshape(-1, 3)
    normals = np.array([(n.x(), n.y(), n.z()) for n in ps.normals()], dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return out, normals / np.maximum(norm, 1e-12)
