"""Classical consolidation through CGAL's Python bindings (``pip install cgal``).

CGAL is an optional extra: :func:`cgal_missing` says why a baseline cannot
run and the harness skips it with that message. The bindings' quirks that
shape this module (seen with cgal 6.0.1):

* every function works in place on a ``Point_set_3``; normals live in its
  normal map, which must exist (``add_normal_map``) before estimation;
* ``remove_outliers`` and ``mst_orient_normals`` only *mark* points removed:
  ``collect_garbage`` must follow each, or WLOP crashes later;
* WLOP crashes with ``select_percentage`` above 100, and clumps points
  without ``require_uniform_sampling``;
* EAR's ``number_of_output_points`` is the total size, not the number added.

Every baseline runs CGAL's documented pipeline: (outlier removal on cases
that have outliers) -> jet normals -> MST orientation -> the method.
"""

from __future__ import annotations

import numpy as np

try:  # the optional extra
    from CGAL import CGAL_Point_set_processing_3 as psp
    from CGAL.CGAL_Point_set_3 import Point_set_3

    _IMPORT_ERROR: str | None = None
except ImportError as exc:  # pragma: no cover - depends on the environment
    psp = None
    Point_set_3 = None
    _IMPORT_ERROR = f"CGAL bindings not importable ({exc}); pip install 'cgal==6.0.1.post202410241521'"

#: Neighbours for spacing, outlier removal, normals and jet smoothing (CGAL's examples use 24).
K = 24


def cgal_missing() -> str | None:
    """Why the CGAL baselines cannot run here, or None when they can."""
    return _IMPORT_ERROR


def to_point_set(points: np.ndarray) -> Point_set_3:
    ps = Point_set_3()
    ps.insert_range(np.ascontiguousarray(points, dtype=np.float64).ravel())
    return ps


def from_point_set(ps: Point_set_3) -> np.ndarray:
    """The live (not removed) points as an (N, 3) array."""
    ps.collect_garbage()
    return np.array([(p.x(), p.y(), p.z()) for p in ps.points()], dtype=np.float64).reshape(-1, 3)


def average_spacing(ps: Point_set_3, k: int = 6) -> float:
    return float(psp.compute_average_spacing(ps, k))


def remove_outliers(ps: Point_set_3, k: int = K) -> None:
    """CGAL's example rule: drop points whose mean distance to their k
    neighbours exceeds twice the average of that same mean over the cloud
    (no outlier share is assumed)."""
    spacing = average_spacing(ps, k)
    psp.remove_outliers(ps, k, 0.0, 100.0, 2.0 * spacing)
    ps.collect_garbage()


def estimate_oriented_normals(ps: Point_set_3, k: int = K) -> None:
    """Jet normals, oriented by a minimum spanning tree (EAR and bilateral need them)."""
    if not ps.has_normal_map():
        ps.add_normal_map()
    psp.jet_estimate_normals(ps, k)
    psp.mst_orient_normals(ps, k)
    ps.collect_garbage()


def prepared(points: np.ndarray, *, outliers: bool, normals: bool) -> Point_set_3:
    ps = to_point_set(points)
    if outliers:
        remove_outliers(ps)
    if normals:
        estimate_oriented_normals(ps)
    return ps


def wlop(points: np.ndarray, *, outliers: bool, radius_spacings: float = 4.0) -> np.ndarray:
    """WLOP at 100% (the input's size), with its density weights on.

    The radius is 4 average spacings: CGAL's advice is a neighbourhood of at
    least two rings of samples, and its default (about 8 spacings) rounds
    fandisk's edges away (edge F@0.005 0.05 vs 0.24 at 4 and 0.63 at 2
    spacings, where it no longer denoises; README, "Baseline settings").
    """
    ps = prepared(points, outliers=outliers, normals=False)
    out = Point_set_3()
    radius = radius_spacings * average_spacing(ps)
    psp.wlop_simplify_and_regularize_point_set(ps, out, 100.0, radius, 35, True)
    return from_point_set(out)


def bilateral(
    points: np.ndarray, *, outliers: bool, iterations: int = 3, k: int = 60, sharpness_angle: float = 25.0
) -> np.ndarray:
    """Edge-aware bilateral projection, repeated as in CGAL's example."""
    ps = prepared(points, outliers=outliers, normals=True)
    for _ in range(iterations):
        psp.bilateral_smooth_point_set(ps, k, 0.0, sharpness_angle)
    return from_point_set(ps)


def jet(points: np.ndarray, *, outliers: bool, k: int = K) -> np.ndarray:
    """Projection onto a locally fitted quadric (jet) per point."""
    ps = prepared(points, outliers=outliers, normals=False)
    psp.jet_smooth_point_set(ps, k)
    return from_point_set(ps)


def ear(
    points: np.ndarray,
    total: int,
    *,
    outliers: bool,
    sharpness_angle: float = 25.0,
    edge_sensitivity: float = 0.0,
    bilateral_iterations: int = 3,
) -> np.ndarray:
    """EAR as published (Huang et al. 2013): edge-aware bilateral resampling,
    which pulls points off the edges, then edge-aware upsampling, which fills
    them back in, to ``total`` points in all.

    Settings are CGAL's example's (sharpness 25, edge sensitivity 0, default
    radius). The bindings' default sensitivity 1 inserts points in clumps
    (density IQR/median 19.5 vs 0.5 on the sharp case) for no better edge
    F-score or normals (README, "Baseline settings").
    """
    ps = prepared(points, outliers=outliers, normals=True)
    for _ in range(bilateral_iterations):
        psp.bilateral_smooth_point_set(ps, 60, 0.0, sharpness_angle)
    psp.edge_aware_upsample_point_set(ps, sharpness_angle, edge_sensitivity, -1.0, int(total))
    return from_point_set(ps)
