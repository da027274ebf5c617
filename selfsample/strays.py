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
strays.

That test misses points a little off the surface: near a crease or a
bore's rim G throws a few tenths of a percent of its points 1-2% of the
diagonal past the edge or into the hole, within 1.5 r_8 of the input but
several noise widths off its surface. The second test judges a point by
its distance to the input's local surface, in units of the scan's own
noise there:

    off(y) = |n . (y - c)| / max(s, FLOOR * r),

with c, n the centroid and PCA normal of the ``SURFACE_K`` input points
nearest to y, s the RMS distance of those points to their own plane (the
noise, plus the curvature or crease the plane does not model, so points
at an edge are judged leniently), and r their mean distance to c (a floor,
so on clean input a point is not judged by a noise of zero). Points with
off > ``SURFACE_SIGMAS`` go too.

Both are post-processing steps the paper does not have; they are on by
default (JobParams.remove_strays) and the benchmarks report both.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from selfsample.events import Share, chunk_starts, within

K = 8
MAX_RATIO = 1.5
#: Input points that describe the local surface around an output point.
SURFACE_K = 16
#: Off-surface distance allowed, in units of the local noise (None: no surface test).
SURFACE_SIGMAS: float | None = 3.0
#: The local noise is taken as at least this share of the neighbourhood's radius.
FLOOR = 0.1
#: Output points per chunk of the surface test ((CHUNK, SURFACE_K, 3) float64 gathers: 12 MB).
CHUNK = 32_768


def support_ratio(points: np.ndarray, reference: np.ndarray, k: int = K, share: Share | None = None) -> np.ndarray:
    """(M,) distance of each point to its nearest reference point, in units
    of that reference point's k-th neighbour distance."""
    tree = cKDTree(reference)
    kth = [min(k + 1, len(reference))]
    r_k = np.empty(len(reference))
    for start in chunk_starts(len(reference), CHUNK, within(share, 0, 0.5)):
        r_k[start : start + CHUNK] = tree.query(reference[start : start + CHUNK], k=kth, workers=-1)[0][:, 0]
    ratio = np.empty(len(points))
    for start in chunk_starts(len(points), CHUNK, within(share, 0.5, 1)):
        dist, nearest = tree.query(points[start : start + CHUNK], k=1, workers=-1)
        ratio[start : start + CHUNK] = dist / np.maximum(r_k[nearest], 1e-12)
    return ratio


def off_surface(
    points: np.ndarray, reference: np.ndarray, k: int = SURFACE_K, share: Share | None = None
) -> np.ndarray:
    """(M,) distance of each point to the plane of its k nearest reference
    points, in units of their own spread about that plane (see the module)."""
    k = min(k, len(reference))
    tree = cKDTree(reference)
    out = np.empty(len(points), dtype=np.float64)
    for start in chunk_starts(len(points), CHUNK, share):
        y = np.asarray(points[start : start + CHUNK], dtype=np.float64)
        nb = reference[tree.query(y, k=k, workers=-1)[1]].astype(np.float64)
        centre = nb.mean(axis=1)
        nb -= centre[:, None]
        values, vectors = np.linalg.eigh(nb.transpose(0, 2, 1) @ nb)
        noise = np.sqrt(np.maximum(values[:, 0], 0.0) / k)
        radius = np.linalg.norm(nb, axis=2).mean(axis=1)
        resid = np.abs(np.einsum("qi,qi->q", y - centre, vectors[:, :, 0]))
        out[start : start + CHUNK] = resid / np.maximum(noise, FLOOR * radius + 1e-12)
    return out


def keep_supported(
    points: np.ndarray,
    reference: np.ndarray,
    n_keep: int,
    rng: np.random.Generator,
    max_ratio: float = MAX_RATIO,
    share: Share | None = None,
) -> np.ndarray:
    """``n_keep`` of ``points`` (pass a few percent more than needed), strays
    first out; if too many are strays, the best supported of them fill up."""
    ratio = support_ratio(points, reference, share=within(share, 0, 0.3))
    if SURFACE_SIGMAS is not None and len(reference) >= 3:
        # One ranking for both tests: a point failing either is a stray.
        off = off_surface(points, reference, share=within(share, 0.3, 1))
        ratio = np.maximum(ratio / max_ratio, off / SURFACE_SIGMAS) * max_ratio
    good = np.flatnonzero(ratio <= max_ratio)
    if len(good) >= n_keep:
        return points[rng.choice(good, size=n_keep, replace=False)]
    order = np.argsort(ratio, kind="stable")
    return points[order[:n_keep]]
