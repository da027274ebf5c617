"""Label input points positive/negative as the paper does (section 3.2), fast enough for 1M points.

The labels are only a loose proxy of the consolidation criterion; the
sampler uses them to over-represent positive points in the targets.

* sharp: PCA normals over the k nearest neighbours; a point's sharpness is
  the sum over its neighbours of the angle between unoriented normals
  (folded to at most 90 degrees, since a PCA normal has no sign; summed in
  radians); positive
  where sharpness exceeds the mean.
* sparse: density ``k / r_k^3`` with ``r_k`` the distance to the k-th
  neighbour; k-means (3 clusters, seeded) on log density; positive = the
  cluster with the smallest centre. The log makes the clusters follow the
  ratios of densities rather than being dominated by the densest patch.
* denoise: no positives; the sampler then draws plain random subsets.

"The k nearest neighbours" include the point itself, as the reference's
``knn(x, x, k)`` does. Points are first put in kd-tree leaf order (nearby
points adjacent in memory, which speeds the kNN query up on large clouds), then
processed in chunks: a neighbour query on all cores, a (chunk, k, 3) gather
and a batched 3x3 eigen-decomposition. Memory is the int32 (N, k) neighbour
table plus about 30 MB per chunk. ``python -m benchmarks.speed.labels``
prints the seconds at 100k and 1M points.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

from .events import Share, chunk_starts, within
from .params import Mode

CHUNK = 32_768
"""Points per chunk: (CHUNK, k, 3) float64 gathers stay near 30 MB at k=40."""

DENSITY_CLUSTERS = 3  # the paper's k-means k (the reference code uses 5)


def _check(points: np.ndarray, k: int) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"expected (N, 3) points, got shape {points.shape}")
    if not 3 <= k <= points.shape[0]:
        raise ValueError(f"k={k} needs 3 <= k <= number of points ({points.shape[0]})")
    return points


def _chunks(n: int, share: Share | None = None) -> Iterator[int]:
    return chunk_starts(n, CHUNK, share)


def spatial_order(points: np.ndarray) -> np.ndarray:
    """A permutation that puts nearby points next to each other (kd-tree leaf order).

    Querying and gathering in this order keeps neighbourhoods in cache: at
    1M points it makes the kNN query 2-3x faster than in scan order.
    """
    return cKDTree(points, balanced_tree=False, compact_nodes=False).indices


def neighbours(points: np.ndarray, k: int, share: Share | None = None) -> np.ndarray:
    """(N, k) int32 indices of each point's k nearest points (itself first).

    Fastest when ``points`` are already in :func:`spatial_order`.
    """
    points = _check(points, k)
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    out = np.empty((points.shape[0], k), dtype=np.int32)
    for start in _chunks(points.shape[0], share):
        _, idx = tree.query(points[start : start + CHUNK], k=k, workers=-1)
        out[start : start + CHUNK] = idx.reshape(-1, k)
    return out


def normals_from_neighbours(points: np.ndarray, idx: np.ndarray, share: Share | None = None) -> np.ndarray:
    """(N, 3) unit PCA normals: the smallest-eigenvalue eigenvector of each neighbourhood."""
    normals = np.empty((points.shape[0], 3), dtype=np.float64)
    for start in _chunks(points.shape[0], share):
        nb = points[idx[start : start + CHUNK]]  # (c, k, 3)
        nb -= nb.mean(axis=1, keepdims=True)  # centred: no cancellation far from the origin
        cov = nb.transpose(0, 2, 1) @ nb  # batched matmul: ~5x faster than einsum here
        _, vectors = np.linalg.eigh(cov)  # ascending eigenvalues
        normals[start : start + CHUNK] = vectors[:, :, 0]
    return normals


def sharpness_from_neighbours(normals: np.ndarray, idx: np.ndarray, share: Share | None = None) -> np.ndarray:
    """(N,) sum of folded angles (radians, each in [0, pi/2]) to the neighbours' normals."""
    out = np.empty(normals.shape[0], dtype=np.float64)
    for start in _chunks(normals.shape[0], share):
        own = normals[start : start + CHUNK, :, None]  # (c, 3, 1)
        cos = np.abs(normals[idx[start : start + CHUNK]] @ own)[:, :, 0]  # (c, k)
        out[start : start + CHUNK] = np.arccos(np.minimum(cos, 1.0)).sum(axis=1)
    return out


def _in_spatial_order(points: np.ndarray, compute: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Run ``compute`` on spatially sorted points and return its rows in the input's order."""
    order = spatial_order(points)
    result_sorted = compute(points[order])
    result = np.empty_like(result_sorted)
    result[order] = result_sorted
    return result


def estimate_normals(points: np.ndarray, k: int, share: Share | None = None) -> np.ndarray:
    """(N, 3) unoriented unit PCA normals over k nearest neighbours."""
    points = _check(points, k)
    return _in_spatial_order(
        points,
        lambda p: normals_from_neighbours(p, neighbours(p, k, within(share, 0, 0.6)), within(share, 0.6, 1)),
    )


def orient_outward(points: np.ndarray, normals: np.ndarray, centre: np.ndarray | None = None) -> np.ndarray:
    """Flip normals to point away from ``centre`` (default: bounding-box centre).

    PCA normals have no sign; a surface reconstruction needs one. Pointing
    away from the centre is right for the closed, roughly star-shaped
    objects the method targets and costs nothing; it is a heuristic, not a
    global orientation propagation.
    """
    points = np.asarray(points, dtype=np.float64)
    if centre is None:
        centre = (points.min(axis=0) + points.max(axis=0)) / 2.0
    flip = np.einsum("ij,ij->i", points - centre, normals) < 0
    oriented = np.array(normals, dtype=np.float64, copy=True)
    oriented[flip] *= -1.0
    return oriented


def sharpness(points: np.ndarray, k: int, normals: np.ndarray | None = None) -> np.ndarray:
    """(N,) sharpness: high on edges and corners, near zero on flat regions."""
    points = _check(points, k)
    order = spatial_order(points)
    sorted_points = points[order]
    idx = neighbours(sorted_points, k)
    if normals is None:
        sorted_normals = normals_from_neighbours(sorted_points, idx)
    else:
        sorted_normals = np.asarray(normals, dtype=np.float64)[order]
    result = np.empty(points.shape[0], dtype=np.float64)
    result[order] = sharpness_from_neighbours(sorted_normals, idx)
    return result


def _sharpness_sorted(points: np.ndarray, k: int, share: Share | None = None) -> np.ndarray:
    idx = neighbours(points, k, within(share, 0, 0.5))
    normals = normals_from_neighbours(points, idx, within(share, 0.5, 0.8))
    return sharpness_from_neighbours(normals, idx, within(share, 0.8, 1))


def _kth_distance(points: np.ndarray, k: int, share: Share | None = None) -> np.ndarray:
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    radius = np.empty(points.shape[0], dtype=np.float64)
    for start in _chunks(points.shape[0], share):
        dist, _ = tree.query(points[start : start + CHUNK], k=[k], workers=-1)
        radius[start : start + CHUNK] = dist[:, 0]
    return radius


def density(points: np.ndarray, k: int, share: Share | None = None) -> np.ndarray:
    """(N,) ``k / r_k^3``, r_k the distance to the k-th nearest point (itself counted)."""
    points = _check(points, k)
    radius = _in_spatial_order(points, lambda p: _kth_distance(p, k, share))
    # k coincident points would give r_k = 0: clamp far below any real spacing.
    floor = 1e-9 * float(np.ptp(points, axis=0).max() or 1.0)
    return k / np.maximum(radius, floor) ** 3


def sparse_labels(log_density: np.ndarray, seed: int) -> np.ndarray:
    """Positive = the k-means cluster (of 3) with the smallest log density centre."""
    values = np.asarray(log_density, dtype=np.float64)
    if np.ptp(values) <= 1e-12 * max(1.0, float(np.abs(values).max())):
        return np.zeros(values.shape[0], dtype=bool)  # uniform density: nothing is sparse
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an empty cluster is harmless here
        centres, assignment = _kmeans(values.reshape(-1, 1), seed)
    used = np.unique(assignment)
    lowest = used[np.argmin(centres[used, 0])]
    return assignment == lowest


def _kmeans(data: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    try:  # scipy >= 1.15 takes rng=; older releases only seed=
        return kmeans2(data, DENSITY_CLUSTERS, minit="++", rng=np.random.default_rng(seed))
    except TypeError:
        return kmeans2(data, DENSITY_CLUSTERS, minit="++", seed=np.random.default_rng(seed))


def label_points(points: np.ndarray, mode: Mode | str, k: int, seed: int = 0, share: Share | None = None) -> np.ndarray:
    """(N,) bool: the positives the sampler over-represents in target subsets."""
    mode = Mode(mode)
    points = _check(points, k)
    if mode is Mode.sharp:
        score = _in_spatial_order(points, lambda p: _sharpness_sorted(p, k, share))
        return score > score.mean()
    if mode is Mode.sparse:
        return sparse_labels(np.log(density(points, k, share)), seed)
    return np.zeros(points.shape[0], dtype=bool)
