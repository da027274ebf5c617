"""Which measure is taken at which output size, for one (case, method) pair.

Sizes are matched the way the issue asks, so no method wins by emitting more
points: the edge F-score and the sharp-region normals use at most the case's
``target_points`` (the size EAR and the engine are both asked for); density
and coverage use a random subset of the input's size (the paper's Table 3
protocol); distances to the surface are means over all output points, which
do not depend on the count.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import metrics as m
from .cases import Case

#: Edge F-score thresholds (unit-diagonal frame); the first is the headline.
TAUS = (0.005, 0.0025)
#: Faces meeting at more than this (degrees between normals) make a sharp edge.
EDGE_ANGLE_DEG = 30.0
#: Spacing of the samples along sharp edges.
EDGE_SPACING = 0.002
#: Input points whose foot on the mesh is this close to a sharp edge form the sharp region.
SHARP_RADIUS = 0.015
#: Neighbours of the PCA normal estimate.
NORMAL_K = 30
#: Neighbours of the density estimate.
DENSITY_K = 10
#: True-surface samples for the coverage measure.
COVERAGE_SAMPLES = 20_000
#: A point is an outlier when farther from the surface than this many noise sigmas ...
OUTLIER_SIGMAS = 3.0
#: ... or, on a noise-free case, than this fraction of the diagonal.
OUTLIER_FLOOR = 0.01
#: ``far_share``: points farther than this from the surface were thrown off it, at any noise level
#: (0.02 of the bounding sphere's radius).
FAR_DISTANCE = 0.01
#: Neighbours of the edge-like detector (surface variation, ``metrics.surface_variation``) ...
EDGE_LIKE_K = 16
#: ... and its threshold: a clean, noise-free sample of the torus has no point above it at
#: 3k to 50k points (99.9th percentile 0.020 at 3k, 0.003 at 20k), a 90-degree crease reaches 0.1.
EDGE_LIKE_THRESHOLD = 0.03
#: Output points on curved faces whose normals are estimated (a deterministic subset, for time).
CURVED_QUERIES = 5_000


@dataclass(frozen=True)
class Truth:
    """What a mesh case knows, computed once and shared by every method."""

    surface: m.SurfaceIndex
    edge_samples: np.ndarray
    surface_samples: np.ndarray
    sharp_query: np.ndarray
    sharp_normals: np.ndarray
    outlier_threshold: float
    #: per mesh face: on a curved surface (``metrics.curved_faces``)
    curved: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


def build_truth(case: Case) -> Truth | None:
    """None for a real scan (no ground truth)."""
    if case.mesh is None:
        return None
    surface = m.SurfaceIndex(case.mesh, seed=case.seed)
    edges = m.sample_segments(m.sharp_edge_segments(case.mesh, EDGE_ANGLE_DEG), EDGE_SPACING)
    samples, _ = case.mesh.sample(COVERAGE_SAMPLES, return_index=True, seed=case.seed + 100)
    threshold = OUTLIER_SIGMAS * case.noise_sigma if case.noise_sigma > 0 else OUTLIER_FLOOR
    query, normals = sharp_region(case, surface, edges, threshold)
    curved = m.curved_faces(case.mesh, EDGE_ANGLE_DEG)
    return Truth(surface, edges, np.asarray(samples), query, normals, threshold, curved)


def sharp_region(
    case: Case, surface: m.SurfaceIndex, edges: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Input points near sharp edges (not outliers) and the normals of their closest faces."""
    if len(edges) == 0:
        return np.empty((0, 3)), np.empty((0, 3))
    dist, face, foot = surface.closest(case.points)
    near_edge = cKDTree(edges).query(foot)[0] <= SHARP_RADIUS
    keep = near_edge & (dist <= threshold)
    return case.points[keep], case.mesh.face_normals[face[keep]]


@dataclass(frozen=True)
class Evaluation:
    """The measures, and each output point's distance to the true surface
    (None without a mesh), which the report's views are coloured by."""

    measures: dict[str, float]
    surface_dist: np.ndarray | None


def evaluate(case: Case, truth: Truth | None, output: np.ndarray, seed: int = 0) -> Evaluation:
    """Every measure that applies to this case, as a flat dict of floats."""
    at_input = m.random_subset(output, case.n, seed)
    spread = m.density_spread(at_input, DENSITY_K)
    res: dict[str, float] = {
        "n_out": float(len(output)),
        "density_q25": spread.q25,
        "density_median": spread.median,
        "density_q75": spread.q75,
        "density_iqr": spread.iqr,
        "density_rel_iqr": spread.rel_iqr,
    }
    if truth is None:
        return Evaluation(res, None)
    dist, face, foot = truth.surface.closest(output)
    sd = m.surface_distance(dist, truth.outlier_threshold)
    res.update(
        dist_mean=sd.mean,
        dist_p95=sd.p95,
        outlier_share=sd.outlier_share,
        far_share=m.far_share(dist, FAR_DISTANCE),
        coverage_p95=m.coverage_p95(truth.surface_samples, at_input),
    )
    idx = _sized(case, len(output), seed)
    if len(truth.edge_samples):
        res.update(_sharp_measures(case, truth, output, dist, idx))
    else:
        res["spurious_edge_share"] = spurious_edge_share(truth, at_input)
    if truth.curved.any():
        res.update(_curved_measures(case, truth, output, (dist, face, foot), idx, seed))
    return Evaluation(res, dist)


def _sized(case: Case, n_out: int, seed: int) -> np.ndarray:
    """Indices of at most ``case.target_points`` outputs: the size every edge and normal measure sees."""
    if n_out <= case.target_points:
        return np.arange(n_out)
    return np.sort(np.random.default_rng(seed).choice(n_out, case.target_points, replace=False))


def _sharp_measures(
    case: Case, truth: Truth, output: np.ndarray, dist: np.ndarray, idx: np.ndarray
) -> dict[str, float]:
    sized = output[idx]
    res: dict[str, float] = {"n_eval": float(len(sized))}
    for tau in TAUS:
        fs = m.edge_fscore(dist[idx], sized, truth.edge_samples, tau)
        res[f"precision@{tau:g}"] = fs.precision
        res[f"recall@{tau:g}"] = fs.recall
        res[f"f@{tau:g}"] = fs.f
    # np.unique drops exact copies, so "input + input" is the input alone.
    joint = np.unique(np.vstack([case.points, sized]), axis=0)
    res["nerr_in_out"] = m.median_normal_error(truth.sharp_query, truth.sharp_normals, joint, NORMAL_K)
    res["nerr_out"] = m.median_normal_error(truth.sharp_query, truth.sharp_normals, sized, NORMAL_K)
    res["sharp_queries"] = float(len(truth.sharp_query))
    return res


def spurious_edge_share(truth: Truth, cloud: np.ndarray) -> float:
    """Share of ``cloud``'s points on the surface (within FAR_DISTANCE) that look
    like a crease to a fixed detector: surface variation over the EDGE_LIKE_K
    nearest points of the cloud above EDGE_LIKE_THRESHOLD.

    Meant for shapes with no crease, where every such point is a false one;
    ``cloud`` is at the input's size so every method's neighbourhoods span
    the same area. Residual noise also reads as edge-like (at sigma 0.25% of
    the diagonal most of a 20k input does), so compare with the input's row.
    """
    if len(cloud) <= EDGE_LIKE_K:
        return float("nan")
    on_surface = truth.surface.distance(cloud) <= FAR_DISTANCE
    edge_like = m.surface_variation(cloud, EDGE_LIKE_K) > EDGE_LIKE_THRESHOLD
    return float(np.mean(edge_like[on_surface])) if on_surface.any() else float("nan")


def _curved_measures(
    case: Case,
    truth: Truth,
    output: np.ndarray,
    closest: tuple[np.ndarray, np.ndarray, np.ndarray],
    idx: np.ndarray,
    seed: int,
) -> dict[str, float]:
    """False sharpening: normals and distances of output points on curved faces,
    away (SHARP_RADIUS) from every crease, where a crease step should leave the
    surface alone. Points off the surface (FAR_DISTANCE) are far_share's and
    left out, or a handful of them would make the mean distance."""
    dist, face, foot = closest
    on = truth.curved[face] & (dist <= FAR_DISTANCE)
    if len(truth.edge_samples):
        on &= cKDTree(truth.edge_samples).query(foot)[0] > SHARP_RADIUS
    res: dict[str, float] = {"curved_points": float(on.sum())}
    if not on.any():
        return res
    query = idx[on[idx]]
    if len(query) > CURVED_QUERIES:
        query = np.sort(np.random.default_rng(seed + 1).choice(query, CURVED_QUERIES, replace=False))
    normals = truth.surface.mesh.face_normals[face[query]]
    res["curved_normal_err"] = m.mean_normal_error(output[query], normals, output[idx], NORMAL_K)
    res["curved_surface"] = float(dist[on].mean())
    return res
