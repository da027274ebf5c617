"""Crease projection: put points near a sharp edge back on the two faces that meet there.

Why: the network places points near sharp edges, but a few hundredths of
the diagonal off: it cuts convex creases and fills concave ones (on the
benchmark's fandisk, 90% of the output points that lie more than 0.5% of the
diagonal off the true surface are within 2% of a sharp edge, and the edge
samples it misses have an output point at a median 0.6%, just past the
edge F-score's 0.5%). A bilateral projection pulls these points further
round (its normals are blurred across the edge); this step instead fits the
two faces and projects onto them, the piecewise fit of robust moving least
squares with sharp features (Fleishman et al. 2005) in its simplest form.

For each point to project, its ``k`` nearest points of the cloud:

1. their PCA normals (``normal_k`` neighbours each) are split into two
   directions by 2-means on unoriented directions;
2. if the directions are at least ``SPLIT_DEG`` apart and each is shared,
   within ``STRICT_DEG``, by at least ``MIN_SIDE`` neighbours (the points
   away from the rounding, whose normals are clean), a least-squares plane
   is fitted to each side's points; otherwise the point stays (a flat or a
   smooth curve: nothing to sharpen);
3. the point moves to the nearer plane when its foot lies on that face's
   side of the other plane, else to the planes' intersection line, and to
   the line anyway when it lies within ``LINE_SHARE`` of the neighbourhood's
   radius from it (that is what puts points on the edge itself);
4. a move longer than half the neighbourhood's radius is refused: the
   two-plane model does not hold there (a corner, a thin part).

Points that could not be placed (mostly: too few neighbours with a clean
normal on one side) get up to ``ROUNDS`` - 1 more tries, each fitted on the
cloud as the previous round left it, where the projected neighbours now
carry clean normals. On one sharp-case model (1,000 iterations) 1 / 2 / 3 /
4 rounds placed 65 / 83 / 89 / 91% of the sharp-labelled points, edge F
0.931 / 0.935 / 0.935 / 0.934 (precision 0.957 / 0.964 / 0.966 / 0.967);
on the held-out blocks case 0.962 / 0.964 / 0.965.

The neighbourhoods are large (``k`` = 96 by default) because the faces'
clean points lie beyond the rounded band; memory stays at a few MB per
chunk of queries.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .labels import estimate_normals

#: Neighbours that the two faces are fitted to.
K = 96
#: Neighbours of each point's own PCA normal.
NORMAL_K = 16
#: Two normal directions closer than this (degrees) are one smooth surface.
SPLIT_DEG = 25.0
#: A neighbour belongs to a face's fit when its normal is this close (degrees) to the face's.
STRICT_DEG = 12.0
#: Points each face's fit needs.
MIN_SIDE = 6
#: A point this close to the crease line (share of the neighbourhood radius) goes onto it.
LINE_SHARE = 0.5
#: 2-means iterations.
ITERATIONS = 4
#: Rounds of projection: a round fits again around the points the last one could
#: not place, whose neighbourhoods now hold the projected points' clean normals.
ROUNDS = 3
#: Queries per chunk: (CHUNK, K, 3) float64 gathers stay near 5 MB.
CHUNK = 2048


def project_to_creases(
    points: np.ndarray, which: np.ndarray, k: int | None = None, normal_k: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points and (N,) bool ``which`` -> (N, 3) points, and (N,) bool: moved.

    Only the points ``which`` selects move; every point supports the fits.
    ``k`` and ``normal_k`` default to :data:`K` and :data:`NORMAL_K`.
    """
    points = np.asarray(points, dtype=np.float64)
    out, moved = points.copy(), np.zeros(len(points), dtype=bool)
    k = min(K if k is None else k, len(points))
    normal_k = NORMAL_K if normal_k is None else normal_k
    if k < 2 * MIN_SIDE or not np.any(which):
        return out, moved
    for _ in range(ROUNDS):
        queries = np.flatnonzero(np.asarray(which, dtype=bool) & ~moved)
        if len(queries) == 0:
            break
        done = _one_round(out, queries, k, normal_k)
        moved[done] = True
    return out, moved


def _one_round(points: np.ndarray, queries: np.ndarray, k: int, normal_k: int) -> np.ndarray:
    """Project ``queries`` (indices) of ``points`` in place, fits on the cloud as it
    was at the round's start; returns the indices that moved."""
    support = points.copy()
    normals = estimate_normals(support, min(normal_k, len(support)))
    tree = cKDTree(support)
    done = []
    for start in range(0, len(queries), CHUNK):
        q = queries[start : start + CHUNK]
        dist, idx = tree.query(support[q], k=k, workers=-1)
        new, ok = _project(support[q], support[idx], normals[idx], dist[:, -1])
        points[q[ok]] = new[ok]
        done.append(q[ok])
    return np.concatenate(done)


def _project(
    p: np.ndarray, nb: np.ndarray, nb_normals: np.ndarray, radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(Q, 3) points, (Q, K, 3) neighbours and their normals, (Q,) radii ->
    (Q, 3) projections and (Q,) bool: where the two-plane model holds."""
    dir_a, dir_b = _two_directions(nb_normals)
    strict = np.cos(np.radians(STRICT_DEG))
    side_a = np.abs(np.einsum("qki,qi->qk", nb_normals, dir_a)) >= strict
    side_b = np.abs(np.einsum("qki,qi->qk", nb_normals, dir_b)) >= strict
    apart = np.abs(np.einsum("qi,qi->q", dir_a, dir_b)) <= np.cos(np.radians(SPLIT_DEG))
    ok = apart & (side_a.sum(1) >= MIN_SIDE) & (side_b.sum(1) >= MIN_SIDE)
    oa, na = _plane(nb, side_a)
    ob, nb_ = _plane(nb, side_b)
    new = _onto_faces(p, oa, na, ob, nb_, LINE_SHARE * radius)
    ok &= np.linalg.norm(new - p, axis=1) <= 0.5 * radius
    return new, ok


def _two_directions(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Q, K, 3) unoriented normals -> two (Q, 3) directions (2-means on lines).

    Starts from the normals' principal direction and the neighbour normal
    farthest from it, so one pass finds a crease's two faces."""
    dir_a = _principal(normals, np.ones(normals.shape[:2], dtype=bool))
    far = np.abs(np.einsum("qki,qi->qk", normals, dir_a)).argmin(axis=1)
    dir_b = normals[np.arange(len(normals)), far]
    for _ in range(ITERATIONS):
        near_a = np.abs(np.einsum("qki,qi->qk", normals, dir_a)) >= np.abs(np.einsum("qki,qi->qk", normals, dir_b))
        dir_a, dir_b = _principal(normals, near_a), _principal(normals, ~near_a)
    return dir_a, dir_b


def _principal(normals: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(Q, 3): the principal axis of each row's masked unoriented normals."""
    scatter = np.einsum("qk,qki,qkj->qij", mask.astype(np.float64), normals, normals)
    return np.linalg.eigh(scatter)[1][:, :, -1]


def _plane(nb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane (origin, unit normal), each (Q, 3), through each row's masked points."""
    w = mask.astype(np.float64)
    origin = np.einsum("qk,qki->qi", w, nb) / np.maximum(w.sum(1), 1.0)[:, None]
    centred = (nb - origin[:, None]) * w[..., None]
    normal = np.linalg.eigh(centred.transpose(0, 2, 1) @ centred)[1][:, :, 0]
    return origin, normal


def _onto_faces(
    p: np.ndarray, oa: np.ndarray, na: np.ndarray, ob: np.ndarray, nb: np.ndarray, line_within: np.ndarray
) -> np.ndarray:
    """(Q, 3): ``p`` on face a or b (their planes cut at each other), or on the crease line."""
    sa = np.einsum("qi,qi->q", p - oa, na)
    sb = np.einsum("qi,qi->q", p - ob, nb)
    foot_a, foot_b = p - sa[:, None] * na, p - sb[:, None] * nb
    # A face is the half of its plane on the side of the other plane where its own points lie.
    a_valid = np.sign(np.einsum("qi,qi->q", foot_a - ob, nb)) == np.sign(np.einsum("qi,qi->q", oa - ob, nb))
    b_valid = np.sign(np.einsum("qi,qi->q", foot_b - oa, na)) == np.sign(np.einsum("qi,qi->q", ob - oa, na))
    # The closest point of the line on both planes: p - [na nb] c with [na nb]^T [na nb] c = (sa, sb).
    basis = np.stack([na, nb], axis=2)
    gram = basis.transpose(0, 2, 1) @ basis + 1e-12 * np.eye(2)
    coef = np.linalg.solve(gram, np.stack([sa, sb], axis=1)[..., None])[..., 0]
    on_line = p - np.einsum("qia,qa->qi", basis, coef)
    take_a = a_valid & (~b_valid | (np.abs(sa) <= np.abs(sb)))
    out = np.where(take_a[:, None], foot_a, np.where(b_valid[:, None], foot_b, on_line))
    near_line = np.linalg.norm(on_line - p, axis=1) <= line_within
    return np.where(near_line[:, None], on_line, out)
