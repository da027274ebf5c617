"""The input's per-point attributes (colour, intensity, scalar fields) on every output point.

The network only moves points, so an output point has no colour of its own:
it takes it from the input points nearest to it. Two rules keep that from
inventing values:

* only neighbours on the same side of a crease count: those whose surface
  normal lies within ``SAME_FACE_DEGREES`` of the output point's. A point on
  a red face beside a blue one stays red up to the edge, never purple. Where
  no neighbour agrees (a point thrown off the surface), the nearest one gives
  its values alone;
* measurements (colour, intensity, any float field) are the inverse-distance
  weighted mean of those neighbours, while integer codes (a LAS class, a
  segment id) are the nearest agreeing neighbour's value: the mean of class 2
  and class 6 is no class at all.

Outputs are processed in chunks, so memory stays a bounded working set
beyond the attribute arrays themselves.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from selfsample.labels import estimate_normals

NEIGHBOURS = 8
SAME_FACE_DEGREES = 30.0
NORMAL_K = 16  # neighbours for the input's normals when the file had none
MEASURED = frozenset({"red", "green", "blue", "alpha", "intensity"})
"""Integer fields that are measurements (blended), not codes (copied from the nearest point)."""
_CHUNK = 1 << 18


def transfer(
    source: np.ndarray,
    attributes: dict[str, np.ndarray],
    target: np.ndarray,
    target_normals: np.ndarray,
    source_normals: np.ndarray | None = None,
    k: int = NEIGHBOURS,
) -> dict[str, np.ndarray]:
    """Each attribute of ``source`` (N, 3) points, at every ``target`` (M, 3) point.

    ``target_normals`` (M, 3) and ``source_normals`` (N, 3, estimated when None)
    may point either way: only the angle between the two surfaces counts.
    Returns (M,) arrays of each attribute's own dtype.
    """
    if not attributes or len(target) == 0:
        return {name: values[:0].copy() for name, values in attributes.items()}
    if source_normals is None:
        source_normals = estimate_normals(source, min(NORMAL_K, len(source) - 1))
    k = min(k, len(source))
    tree = cKDTree(source)
    out = {name: np.empty(len(target), dtype=values.dtype) for name, values in attributes.items()}
    cos_limit = np.cos(np.radians(SAME_FACE_DEGREES))
    tiny = (1e-9 * float(np.ptp(source, axis=0).max() or 1.0)) ** 2
    for start in range(0, len(target), _CHUNK):
        stop = min(start + _CHUNK, len(target))
        dist, idx = tree.query(target[start:stop], k=k)
        dist, idx = dist.reshape(stop - start, k), idx.reshape(stop - start, k)
        cos = np.abs(np.einsum("mkc,mc->mk", source_normals[idx], target_normals[start:stop]))
        agree = cos >= cos_limit
        agree[:, 0] |= ~agree.any(axis=1)  # nobody agrees: the nearest alone
        weights = agree / (dist**2 + tiny)
        weights /= weights.sum(axis=1, keepdims=True)
        nearest = idx[np.arange(stop - start), np.argmax(agree, axis=1)]  # idx is sorted by distance
        for name, values in attributes.items():
            out[name][start:stop] = _blend(name, values, idx, weights, nearest)
    return out


def _blend(name: str, values: np.ndarray, idx: np.ndarray, weights: np.ndarray, nearest: np.ndarray) -> np.ndarray:
    if values.dtype.kind == "f":
        return np.einsum("mk,mk->m", weights, values[idx])
    if values.dtype.kind in "iu" and name in MEASURED:
        info = np.iinfo(values.dtype)
        mean = np.einsum("mk,mk->m", weights, values[idx].astype(np.float64))
        return np.clip(np.rint(mean), info.min, info.max).astype(values.dtype)
    return values[nearest]
