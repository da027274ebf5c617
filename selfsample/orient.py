"""Consistent, outward normal orientation for the output cloud.

PCA normals have no sign: on a sphere about half of them point inward,
and a surface reconstruction (Poisson, a renderer's lighting) needs them
all on one side. Two sources of a sign, best first:

* the input's own normals, when the scan carried them (scanners orient
  them towards the sensor, i.e. outward): each output normal takes the
  sign of its nearest input point's normal;
* otherwise a propagation over the neighbour graph (Hoppe et al. 1992,
  the method behind CGAL's ``mst_orient_normals``): a minimum spanning
  tree over the k-NN graph with weight 1 - |n_i . n_j|, so signs travel
  between nearly parallel normals first, and a seed per connected part
  whose normal is made to point away from that part's centroid. The seed
  is the part's point farthest from its centroid: it lies on the convex
  hull, where the outward normal is the direction from the centroid.

This is scipy (a kd-tree, a sparse MST, a BFS) rather than CGAL's
bindings, which copy every point through Python objects (about 1 s per
100 000 points each way); above ``MST_MAX_POINTS`` points the tree is built
over a random subset and the rest take the sign of their nearest oriented
subset point, so the cost stays bounded for outputs of millions of points.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

#: Neighbours of the orientation graph (CGAL's examples use 12-24).
ORIENT_K = 12
#: Above this many points the spanning tree is built over a subset of this size.
MST_MAX_POINTS = 200_000
#: Added to every edge weight: scipy drops zero-weight edges (parallel normals).
_EPS = 1e-6


def orient_normals(
    points: np.ndarray,
    normals: np.ndarray,
    reference_points: np.ndarray | None = None,
    reference_normals: np.ndarray | None = None,
    *,
    k: int = ORIENT_K,
    seed: int = 0,
) -> np.ndarray:
    """(N, 3) normals flipped so they are consistently oriented, outward.

    With ``reference_points`` / ``reference_normals`` (the input and the
    normals it came with), each normal takes the sign of its nearest
    reference point's normal; without, the spanning-tree propagation.
    Directions are never changed, only signs; zero normals stay zero.
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if points.shape != normals.shape or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points {points.shape} and normals {normals.shape} must both be (N, 3)")
    if len(points) == 0:
        return normals.copy()
    if reference_points is not None and reference_normals is not None and len(reference_points) > 0:
        return transfer_signs(points, normals, reference_points, reference_normals)
    if len(points) <= MST_MAX_POINTS:
        return _flip(normals, mst_signs(points, normals, k))
    rng = np.random.default_rng(seed)
    subset = rng.choice(len(points), size=MST_MAX_POINTS, replace=False)
    oriented = _flip(normals[subset], mst_signs(points[subset], normals[subset], k))
    return transfer_signs(points, normals, points[subset], oriented)


def transfer_signs(
    points: np.ndarray, normals: np.ndarray, reference_points: np.ndarray, reference_normals: np.ndarray
) -> np.ndarray:
    """Flip each normal that points against its nearest reference point's normal."""
    _, nearest = cKDTree(np.asarray(reference_points, dtype=np.float64)).query(points, k=1, workers=-1)
    ref = np.asarray(reference_normals, dtype=np.float64)[nearest]
    return _flip(normals, np.einsum("ij,ij->i", normals, ref) >= 0)


def mst_signs(points: np.ndarray, normals: np.ndarray, k: int = ORIENT_K) -> np.ndarray:
    """(N,) bool: True where a normal is to be kept, False where flipped.

    Node ``n`` is a virtual root joined to one seed per connected part of
    the k-NN graph, so one BFS over the forest reaches every point; the
    sign of a point is the parity of flips along its path from the root,
    and each part as a whole then points outward (:func:`_outward_parts`).
    """
    n = len(points)
    k = min(k, n - 1)
    if k < 1:
        return np.einsum("ij,ij->i", normals, points - points.mean(axis=0)) >= 0
    _, idx = cKDTree(points).query(points, k=k + 1, workers=-1)
    rows = np.repeat(np.arange(n), k)
    cols = idx[:, 1:].ravel()
    weight = np.maximum(1.0 - np.abs(np.einsum("ij,ij->i", normals[rows], normals[cols])), 0.0) + _EPS
    tree = minimum_spanning_tree(coo_matrix((weight, (rows, cols)), shape=(n, n)).tocsr())
    parts, label = connected_components(tree, directed=False)
    seeds = _seeds(points, label, parts)
    tree = tree.tocoo()
    graph = coo_matrix(
        (
            np.ones(len(tree.data) + parts),
            (np.concatenate([tree.row, np.full(parts, n)]), np.concatenate([tree.col, seeds])),
        ),
        shape=(n + 1, n + 1),
    ).tocsr()
    _, parent = breadth_first_order(graph, n, directed=False, return_predecessors=True)
    flip = np.zeros(n + 1, dtype=bool)  # flip[i]: i disagrees with its parent
    child = np.flatnonzero(parent[:n] >= 0)
    up = parent[child]
    inner = up < n
    flip[child[inner]] = np.einsum("ij,ij->i", normals[child[inner]], normals[up[inner]]) < 0
    keep = ~_path_parity(flip, np.where(parent >= 0, parent, n), root=n)[:n]
    return _outward_parts(points, normals, keep, label, _centroids(points, label, parts))


def _outward_parts(
    points: np.ndarray, normals: np.ndarray, keep: np.ndarray, label: np.ndarray, centroids: np.ndarray
) -> np.ndarray:
    """Flip every part whose normals, as oriented, point inward on the whole.

    A closed surface's outward normals give a positive flux of ``p - centroid``
    (three times its volume; uniform samples approximate it), however the part
    is shaped. The seed alone is one point: on a rib or fin sticking out, the
    farthest point's normal is near perpendicular to its radius, and its sign
    then decides the whole part by a coin flip.
    """
    signed = np.where(keep, 1.0, -1.0)[:, None] * normals
    flux = np.bincount(
        label, weights=np.einsum("ij,ij->i", signed, points - centroids[label]), minlength=len(centroids)
    )
    return keep ^ (flux < 0)[label]


def _seeds(points: np.ndarray, label: np.ndarray, parts: int) -> np.ndarray:
    """Per part, the index of its point farthest from the part's centroid."""
    dist = np.linalg.norm(points - _centroids(points, label, parts)[label], axis=1)
    order = np.lexsort((-dist, label))  # by part, farthest first
    first = np.flatnonzero(np.r_[True, label[order][1:] != label[order][:-1]])
    return order[first]


def _centroids(points: np.ndarray, label: np.ndarray, parts: int) -> np.ndarray:
    counts = np.bincount(label, minlength=parts).astype(np.float64)[:, None]
    sums = np.stack([np.bincount(label, weights=points[:, d], minlength=parts) for d in range(3)], axis=1)
    return sums / counts


def _path_parity(flip: np.ndarray, parent: np.ndarray, root: int) -> np.ndarray:
    """XOR of ``flip`` along each node's path to ``root`` (pointer jumping:
    log2(depth) vectorised steps, where a spanning tree's paths can be
    thousands of nodes long)."""
    parity = flip.copy()
    parity[root] = False
    up = parent.copy()
    up[root] = root
    while not np.all(up == root):
        parity = parity ^ parity[up]
        up = up[up]
    return parity


def _flip(normals: np.ndarray, keep: np.ndarray) -> np.ndarray:
    return np.where(keep[:, None], normals, -normals)
