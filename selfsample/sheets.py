"""The scan's sheets: filtered points held to the sheet of the scan they came from.

Where two sheets of a part lie closer than a smoothing neighbourhood (a rib,
a thin wall, the two sides of a slot), the bilateral filter averages across
them: its neighbours come from both sides, and its normals, oriented by a
spanning tree, point the same way on both (a tree edge across the wall is as
cheap as one along it). On the thin family's ribbed box (a rib 0.019 of the
diagonal thick, 7.6 noise sigmas, 2 input spacings), G's points lay on both
walls and the filter put them on the rib's midline: 4.7% of the output ended
more than 3 noise sigmas off the surface.

The scan still shows both walls, and a robust implicit moving-least-squares
projection (Kolluri 2008, with the robust weights of Oztireli et al. 2009)
finds the one a point belongs to. A point y moves along its normal n (its
nearest scan point's) by the weighted mean of its heights h_j = n_j . (y - x_j)
over the tangent planes of its K nearest scan points x_j, weighted by

* distance:        exp(-(|y - x_j| / (WIDTH r_K))^2), r_K the K-th distance;
* normal agreement: exp(-((1 - |n . n_j|) / (1 - cos ANGLE))^2), so across a
  crease the other face does not count;
* the height itself: exp(-(h_j / (RANGE_SIGMAS noise))^2), so the planes of the
  other wall, several noise widths away, weigh nothing.

It is noisier than the bilateral filter on open faces (one pass over the
scan's own noisy planes), so it is a guard, not a replacement: a filtered
point stays where the filter put it unless that lies more than
``GUARD_SIGMAS`` noise widths from where the projection puts the unfiltered
point. One model per family, its output stage rerun with and without the
guard (20k points, 40k out): ribbed box edge F 0.770 -> 0.836, surface
distance 0.00206 -> 0.00152, 3-sigma outliers 4.7% -> 1.1%; flange outliers
0.105% -> 0.06%; the planar and filleted parts within 0.002 of edge F.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from selfsample.events import Share, chunk_starts, within
from selfsample.reference import NORMAL_K, Reference

#: Scan points each projection weighs.
K = 48
#: Spatial kernel width, a share of the distance to the K-th scan point.
WIDTH = 0.7
#: Range kernel width, in noise widths: a plane farther than this barely counts.
RANGE_SIGMAS = 2.0
#: Scan normals further apart than this (degrees) are treated as two faces.
ANGLE = 25.0
#: Projection steps (each re-weighs the heights from where the last one left the point).
STEPS = 2
#: A filtered point farther than this many noise widths from the projection is replaced by it.
GUARD_SIGMAS = 1.5
#: Queries per chunk ((CHUNK, K, 3) float64 gathers: 19 MB).
CHUNK = 16_384


def onto_sheets(
    points: np.ndarray,
    scan: np.ndarray | Reference,
    scan_normals: np.ndarray,
    noise: float,
    share: Share | None = None,
) -> np.ndarray:
    """(M, 3) points, each projected onto the scan's sheet nearest to it (see the module)."""
    points = np.asarray(points, dtype=np.float64)
    out = points.copy()
    if len(points) == 0 or len(scan) < 3:
        return out
    ref = Reference.of(scan)
    k = min(K, len(ref))
    for start in chunk_starts(len(points), CHUNK, share):
        y = out[start : start + CHUNK]
        for _ in range(STEPS):
            height, normal = _height(y, ref.points, scan_normals, ref.tree, k, max(noise, 1e-12))
            y -= height[:, None] * normal
    return out


def held_to_sheets(
    raw: np.ndarray, filtered: np.ndarray, scan: np.ndarray | Reference, noise: float, share: Share | None = None
) -> np.ndarray:
    """``filtered`` (M, 3), with each row that lies more than ``GUARD_SIGMAS`` noise
    widths from its ``raw`` row's projection onto the scan's sheets replaced by that projection."""
    filtered = np.asarray(filtered, dtype=np.float64)
    if len(filtered) == 0 or len(scan) <= NORMAL_K:
        return filtered
    ref = Reference.of(scan)
    projected = onto_sheets(raw, ref, ref.normals(within(share, 0, 0.2)), noise, within(share, 0.2, 1))
    off = np.linalg.norm(filtered - projected, axis=1) > GUARD_SIGMAS * noise
    return np.where(off[:, None], projected, filtered)


def _height(
    y: np.ndarray, scan: np.ndarray, scan_normals: np.ndarray, tree: cKDTree, k: int, noise: float
) -> tuple[np.ndarray, np.ndarray]:
    """(Q,) the weighted mean height of each point over its neighbours' tangent planes,
    and (Q, 3) the normal it is measured along (the nearest scan point's)."""
    dist, idx = tree.query(y, k=k, workers=-1)
    own = scan_normals[idx[:, 0]]
    nn = scan_normals[idx]
    agree = np.einsum("qkj,qj->qk", nn, own)
    nn = nn * np.where(agree < 0, -1.0, 1.0)[..., None]
    h = np.einsum("qkj,qkj->qk", nn, y[:, None] - scan[idx])
    width = np.maximum(dist[:, -1:] * WIDTH, 1e-12)
    w = (
        np.exp(-((dist / width) ** 2))
        * np.exp(-(((1 - np.abs(agree)) / (1 - np.cos(np.radians(ANGLE)))) ** 2))
        * np.exp(-((h / (RANGE_SIGMAS * noise)) ** 2))
    )
    return (w * h).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300), own
