"""The benchmark's measures, each a small pure function of point arrays.

Definitions are in ``README.md`` next to this file; the docstrings say why a
measure is computed the way it is. All inputs are in the case's unit frame
(bounding-box diagonal 1, see :mod:`benchmarks.quality.cases`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree


def random_subset(points: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` points drawn without replacement, or all of them if there are fewer.

    Random rather than farthest-point sampling on purpose: FPS spreads points
    evenly by construction and would hide the very density distribution the
    density measure is meant to read.
    """
    if len(points) <= n:
        return points
    idx = np.random.default_rng(seed).choice(len(points), size=n, replace=False)
    return points[np.sort(idx)]


# ---------------------------------------------------------------- density
def knn_density(points: np.ndarray, k: int = 10) -> np.ndarray:
    """The paper's per-point density ``k / (max kNN distance)^3``.

    The point itself is not one of its neighbours. Exact duplicates would give
    a zero radius; it is floored at 1e-9 so they read as very dense, not inf.
    """
    if len(points) <= k:
        raise ValueError(f"need more than k={k} points, got {len(points)}")
    dist, _ = cKDTree(points).query(points, k=k + 1)
    radius = np.maximum(dist[:, -1], 1e-9)
    return k / radius**3


@dataclass(frozen=True)
class DensitySpread:
    """Quartiles of the density; ``iqr`` is the paper's Table 3 number and
    ``rel_iqr`` = iqr / median is the same spread without the overall scale."""

    q25: float
    median: float
    q75: float

    @property
    def iqr(self) -> float:
        return self.q75 - self.q25

    @property
    def rel_iqr(self) -> float:
        return self.iqr / self.median


def density_spread(points: np.ndarray, k: int = 10) -> DensitySpread:
    """Quartiles of :func:`knn_density` over the cloud."""
    q25, q50, q75 = np.percentile(knn_density(points, k), [25, 50, 75])
    return DensitySpread(float(q25), float(q50), float(q75))


# ------------------------------------------------------- distance to mesh
class SurfaceIndex:
    """Exact point-to-mesh distances without an R-tree.

    Step 1, an upper bound: a dense area-uniform sampling of the mesh (plus
    every face centroid) goes into a cKDTree, and the faces of a query's
    ``candidates`` nearest samples are tested exactly with
    ``trimesh.triangles.closest_point``. Step 2, exactness: a face can only
    be closer than that bound ``d`` if its centroid lies within ``d`` plus its
    circumradius, so every such face (a ball query on a centroid cKDTree) is
    tested too. The result is exact for every point within ``exact_within``
    of the surface; farther points (gross outliers) keep the step-1 distance,
    a true distance to some face and never below the exact one. (trimesh's
    own ``proximity.closest_point`` needs the rtree package; this needs none.)
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        samples: int = 200_000,
        candidates: int = 8,
        seed: int = 0,
        exact_within: float = 0.05,
    ):
        pts, faces = trimesh.sample.sample_surface(mesh, samples, seed=seed)
        self.mesh = mesh
        self._faces = np.concatenate([faces, np.arange(len(mesh.faces))])
        self._tree = cKDTree(np.vstack([pts, mesh.triangles_center]))
        self._centres = cKDTree(mesh.triangles_center)
        self._radius = np.linalg.norm(mesh.triangles - mesh.triangles_center[:, None], axis=2).max(axis=1)
        self._k = candidates
        self._exact_within = exact_within

    def closest(self, query: np.ndarray, chunk: int = 20_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance, closest face index and closest point for every query point."""
        query = np.asarray(query, dtype=np.float64)
        dist = np.empty(len(query))
        face = np.empty(len(query), dtype=np.int64)
        where = np.empty((len(query), 3))
        for start in range(0, len(query), chunk):
            sl = slice(start, start + chunk)
            d, f, p = self._candidates(query[sl])
            dist[sl], face[sl], where[sl] = self._refine(query[sl], d, f, p)
        return dist, face, where

    def distance(self, query: np.ndarray) -> np.ndarray:
        return self.closest(query)[0]

    def _candidates(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _, idx = self._tree.query(q, k=self._k)
        return self._best(q, np.repeat(np.arange(len(q)), self._k), self._faces[idx].ravel(), len(q))

    def _refine(self, q, d, f, p):
        near = np.flatnonzero(d <= self._exact_within)
        if len(near) == 0:
            return d, f, p
        balls = self._centres.query_ball_point(q[near], d[near] + self._radius.max())
        counts = np.fromiter((len(b) for b in balls), dtype=np.int64, count=len(balls))
        rows = np.repeat(np.arange(len(near)), counts)
        faces = np.fromiter((i for b in balls for i in b), dtype=np.int64, count=int(counts.sum()))
        gap = np.linalg.norm(q[near][rows] - self.mesh.triangles_center[faces], axis=1) - self._radius[faces]
        keep = gap <= d[near][rows]
        dd, ff, pp = self._best(q[near], rows[keep], faces[keep], len(near))
        better = dd < d[near]
        d, f, p = d.copy(), f.copy(), p.copy()
        d[near[better]], f[near[better]], p[near[better]] = dd[better], ff[better], pp[better]
        return d, f, p

    def _best(self, q: np.ndarray, rows: np.ndarray, faces: np.ndarray, n: int):
        """Per query row, the nearest of the (row, face) pairs given (each row needs >= 1 pair,
        rows without one get inf)."""
        dist = np.full(n, np.inf)
        face = np.zeros(n, dtype=np.int64)
        where = np.zeros((n, 3))
        for s in range(0, len(rows), 1_000_000):  # bounded memory per batch of pairs
            r, fc = rows[s : s + 1_000_000], faces[s : s + 1_000_000]
            cp = trimesh.triangles.closest_point(self.mesh.triangles[fc], q[r])
            d = np.linalg.norm(cp - q[r], axis=1)
            order = np.lexsort((d, r))
            r_sorted = r[order]
            first = order[np.concatenate([[True], r_sorted[1:] != r_sorted[:-1]])]
            win = d[first] < dist[r[first]]
            sel = first[win]
            dist[r[sel]], face[r[sel]], where[r[sel]] = d[sel], fc[sel], cp[sel]
        return dist, face, where


@dataclass(frozen=True)
class SurfaceDistance:
    mean: float
    p95: float
    outlier_share: float


def surface_distance(dist: np.ndarray, outlier_threshold: float) -> SurfaceDistance:
    """Mean and 95th percentile of point-to-surface distances, and the share
    of points farther than ``outlier_threshold`` (the denoising graphs' axes)."""
    return SurfaceDistance(
        mean=float(dist.mean()),
        p95=float(np.percentile(dist, 95)),
        outlier_share=float(np.mean(dist > outlier_threshold)),
    )


def coverage_p95(surface_samples: np.ndarray, points: np.ndarray) -> float:
    """95th percentile of the distance from true-surface samples to the cloud.

    Large where the cloud leaves part of the surface empty: a hole or a region
    a method drained of points while evening out the density.
    """
    d, _ = cKDTree(points).query(surface_samples)
    return float(np.percentile(d, 95))


# ------------------------------------------------------------- sharp edges
def sharp_edge_segments(mesh: trimesh.Trimesh, angle_deg: float = 30.0) -> np.ndarray:
    """Mesh edges whose faces meet at more than ``angle_deg`` (between face
    normals, i.e. 180 minus the interior dihedral angle), as (E, 2, 3)."""
    mask = mesh.face_adjacency_angles > np.radians(angle_deg)
    return mesh.vertices[mesh.face_adjacency_edges[mask]]


def sample_segments(segments: np.ndarray, spacing: float) -> np.ndarray:
    """Points along each segment, about ``spacing`` apart, at cell centres so
    shared endpoints are not counted twice."""
    if len(segments) == 0:
        return np.empty((0, 3))
    a, b = segments[:, 0], segments[:, 1]
    counts = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / spacing).astype(int))
    seg = np.repeat(np.arange(len(segments)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    t = (np.arange(counts.sum()) - first + 0.5) / counts[seg]
    return a[seg] + t[:, None] * (b[seg] - a[seg])


@dataclass(frozen=True)
class FScore:
    precision: float
    recall: float

    @property
    def f(self) -> float:
        s = self.precision + self.recall
        return 0.0 if s == 0 else 2 * self.precision * self.recall / s


def edge_fscore(surface_dist: np.ndarray, points: np.ndarray, edge_samples: np.ndarray, tau: float) -> FScore:
    """Edge F-score at ``tau`` (the paper's Table 1 idea, as the issue words it).

    precision: share of output points within ``tau`` of the true surface
    (``surface_dist`` holds their distances); recall: share of sharp-edge
    samples with an output point within ``tau``. A method scores high only if
    it stays on the surface and also puts points on every sharp edge.
    """
    precision = float(np.mean(surface_dist <= tau))
    d, _ = cKDTree(points).query(edge_samples)
    return FScore(precision=precision, recall=float(np.mean(d <= tau)))


# ------------------------------------------------------------------ normals
def pca_normals(query: np.ndarray, cloud: np.ndarray, k: int) -> np.ndarray:
    """Unoriented PCA normals at ``query`` from their ``k`` nearest points of ``cloud``
    (the eigenvector of the smallest eigenvalue of the neighbourhood covariance)."""
    _, idx = cKDTree(cloud).query(query, k=k)
    nb = cloud[idx]
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def unoriented_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between lines (0..90 degrees): PCA normals have no sign."""
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    cos = np.abs(np.sum(a * b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def median_normal_error(query: np.ndarray, true_normals: np.ndarray, cloud: np.ndarray, k: int) -> float:
    """Median angle (degrees) between PCA normals estimated at ``query`` from
    ``cloud`` and the true normals (the paper's Table 2 protocol)."""
    if len(query) == 0:
        return float("nan")
    return float(np.median(unoriented_angle_deg(pca_normals(query, cloud, k), true_normals)))


def mean_normal_error(query: np.ndarray, true_normals: np.ndarray, cloud: np.ndarray, k: int) -> float:
    """Mean angle (degrees) of :func:`pca_normals` at ``query`` against the true
    normals: the mean, not the median, so a minority of points bent by a false
    crease on a curved face shows in the number."""
    if len(query) == 0:
        return float("nan")
    return float(np.mean(unoriented_angle_deg(pca_normals(query, cloud, k), true_normals)))


# ----------------------------------------------------- off the flat faces
def far_share(surface_dist: np.ndarray, far: float) -> float:
    """Share of points farther than ``far`` from the true surface.

    A fixed distance, unlike ``outlier_share``'s noise-relative one, so a
    point thrown off the surface counts the same at every noise level.
    """
    return float(np.mean(surface_dist > far)) if len(surface_dist) else float("nan")


def surface_variation(points: np.ndarray, k: int = 16) -> np.ndarray:
    """Pauly's surface variation l0 / (l0 + l1 + l2) of each point's ``k``
    nearest points (itself included): about 0 on a smooth, densely sampled
    surface, up to 1/3 where the neighbourhood is no surface at all, and well
    above the smooth level where two faces meet. It needs no normals and no
    method's labels, so it scores every method's output the same way."""
    _, idx = cKDTree(points).query(points, k=min(k, len(points)))
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    eig = np.linalg.eigvalsh(np.einsum("mki,mkj->mij", nb, nb))
    return eig[:, 0] / np.maximum(eig.sum(axis=1), 1e-30)


def curved_faces(
    mesh: trimesh.Trimesh, sharp_deg: float = 30.0, flat_deg: float = 0.5, narrow: float = 0.03
) -> np.ndarray:
    """Which faces tessellate a curved surface (a bore, a fillet, a freeform patch).

    Faces are grouped into coplanar patches (neighbours within ``flat_deg``). A
    patch is curved when it meets a neighbour at a smooth angle (``flat_deg``
    to ``sharp_deg``) and is narrow: 2 * area / perimeter, its width for a
    strip or a ring, below ``narrow``. The width test keeps a large planar face
    out that merely touches a fillet at its tangent line, where the
    neighbouring-normal test alone would mark the whole face curved.
    """
    angles = np.degrees(mesh.face_adjacency_angles)
    adj = mesh.face_adjacency
    label, n_patch = _coplanar_patches(len(mesh.faces), adj[angles < flat_deg])
    bordered = np.zeros(n_patch, dtype=bool)
    bordered[label[adj[(angles >= flat_deg) & (angles <= sharp_deg)].ravel()]] = True
    area = np.bincount(label, weights=mesh.area_faces, minlength=n_patch)
    ends = mesh.vertices[mesh.face_adjacency_edges]
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    cut = label[adj[:, 0]] != label[adj[:, 1]]
    perimeter = np.bincount(label[adj[cut].ravel()], weights=np.repeat(length[cut], 2), minlength=n_patch)
    width = 2 * area / np.maximum(perimeter, 1e-12)
    return (bordered & (width < narrow))[label]


def _coplanar_patches(n_faces: int, pairs: np.ndarray) -> tuple[np.ndarray, int]:
    """Connected components of the faces joined by ``pairs``: (label per face, count)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n_faces, n_faces))
    count, label = connected_components(graph, directed=False)
    return label, int(count)
