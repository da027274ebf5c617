"""Strays: synthesised points with no support in the input.

A point G places far outside the scanned surface -- farther from every
input point than the input's own local spacing -- is not a consolidation
of anything the scanner saw; on a real scan (anchor.xyz, sharp mode, 444
iterations) about 1% of the output were such points, a visible halo
around the part. The support of a synthesised point y is

    ratio(y) = ||y - x|| / r_k(x),   x = the input point nearest to y,

with r_k(x) the distance from x to its k-th nearest input point. The ratio
adapts to the local density, so points that fill a sparse region (where
r_k is large) keep their support. Points with ratio > ``max_ratio`` are
strays. This is a post-processing step the paper does not have; it is on
by default (JobParams.remove_strays) and the benchmarks report both.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

K = 8
MAX_RATIO = 1.5


def support_ratio(points: np.ndarray, reference: np.ndarray, k: int = K) -> np.ndarray:
    """(M,) distance of each point to its nearest reference point, in units
    of that reference point's k-th neighbour distance."""
    tree = cKDTree(reference)
    r_k = tree.query(reference, k=min(k + 1, len(reference)), workers=-1)[0][:, -1]
    dist, nearest = tree.query(points, k=1, workers=-1)
    return dist / np.maximum(r_k[nearest], 1e-12)


def keep_supported(
    points: np.ndarray, reference: np.ndarray, n_keep: int, rng: np.random.Generator, max_ratio: float = MAX_RATIO
) -> np.ndarray:
    """``n_keep`` of ``points`` (pass a few percent more than needed), strays
    first out; if too many are strays, the best supported of them fill up."""
    ratio = support_ratio(points, reference)
    good = np.flatnonzero(ratio <= max_ratio)
    if len(good) >= n_keep:
        return points[rng.choice(good, size=n_keep, replace=False)]
    order = np.argsort(ratio, kind="stable")
    return points[order[:n_keep]]
