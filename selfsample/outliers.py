"""Outliers of the input: points far from the surface the rest of the scan describes.

Scanners return stray points (specular highlights, mixed pixels at
silhouettes). Left in, they poison every later step: they are labelled
"sharp" (their normals are noise), they enter target subsets, so the network
learns to put points near them, and :mod:`selfsample.strays` then keeps
those points, since the outliers support them. Classical pipelines
(CGAL's, the benchmark's baselines) remove them first; so does this
engine, before labelling and training.

The test is local, so it does not mistake a sparse region for outliers
(sparse mode exists for those): a point's mean distance to its ``k``
nearest neighbours is compared with the median of the same quantity over
those neighbours,

    ratio(x) = dbar_k(x) / median_{y in N_k(x)} dbar_k(y),

and points with ``ratio > MAX_RATIO`` are outliers. On an evenly or
smoothly unevenly sampled surface the ratio stays near 1; a point off the
surface has surface points as neighbours, whose own spacing is small, so
its ratio grows with its distance from the surface. A global threshold
alone (CGAL's "2x the average spacing") would instead remove the sparse end
of a scan whose density varies 10x.

Outliers far out in empty space have each other as neighbours, and their
local ratio is near 1 too, so a second, global test catches them: a mean
neighbour distance above ``GLOBAL_RATIO`` times the cloud's median. 8x the
median spacing is 64x the median density, a far wider spread than any
scan's (spot at 10x density fall-off spans about 3x in spacing).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from selfsample.events import Share, chunk_starts, within

K = 16
MAX_RATIO = 2.5
GLOBAL_RATIO = 8.0
#: Never remove more than this share: a cloud where "most points are
#: outliers" is a cloud the test does not understand, not a cloud to empty.
MAX_SHARE = 0.2
#: Points per neighbour query: bounded memory on a scan of millions.
CHUNK = 65_536


def outlier_ratio(points: np.ndarray, k: int = K, share: Share | None = None) -> np.ndarray:
    """(N,) the larger of each point's local ratio (its mean k-NN distance
    over the median of its neighbours') and its global ratio (over the
    cloud's median) scaled so that ``GLOBAL_RATIO`` maps to ``MAX_RATIO``."""
    k = min(k, len(points) - 1)
    tree = cKDTree(points)
    n = len(points)
    mean_d = np.empty(n)
    idx = np.empty((n, k), dtype=np.int32)  # a scan's neighbour lists, at a quarter of a query's memory
    for start in chunk_starts(n, CHUNK, within(share, 0, 0.9)):
        dist, nb = tree.query(points[start : start + CHUNK], k=k + 1, workers=-1)
        mean_d[start : start + CHUNK] = dist[:, 1:].mean(axis=1)
        idx[start : start + CHUNK] = nb[:, 1:]
    local = np.empty(n)
    for start in chunk_starts(n, CHUNK, within(share, 0.9, 1)):
        local[start : start + CHUNK] = np.median(mean_d[idx[start : start + CHUNK]], axis=1)
    local = mean_d / np.maximum(local, 1e-12)
    overall = mean_d / max(float(np.median(mean_d)), 1e-12) * (MAX_RATIO / GLOBAL_RATIO)
    return np.maximum(local, overall)


def _kept(ratio: np.ndarray, n_min: int) -> np.ndarray:
    """(N,) bool: the points that pass the test, or, when fewer than ``n_min``
    do, the ``n_min`` least isolated ones."""
    keep = ratio <= MAX_RATIO
    if keep.sum() < n_min:
        keep = np.zeros(len(ratio), dtype=bool)
        keep[np.argsort(ratio, kind="stable")[:n_min]] = True
    return keep


def inlier_mask(points: np.ndarray, k: int = K, share: Share | None = None) -> np.ndarray:
    """(N,) bool, True for the points to keep (at least ``1 - MAX_SHARE`` of them)."""
    n = len(points)
    if n <= k + 1:
        return np.ones(n, dtype=bool)
    return _kept(outlier_ratio(points, k, share), int(np.ceil((1.0 - MAX_SHARE) * n)))


def drop_outliers(points: np.ndarray, n_min: int, share: Share | None = None) -> np.ndarray:
    """``points`` without their outliers, but never fewer than ``n_min`` of
    them: if too many fail the test, the least isolated of those fill up."""
    if len(points) <= K + 1:
        return points
    return points[_kept(outlier_ratio(points, share=share), n_min)]
