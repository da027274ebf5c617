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
   two-plane model does not hold there (a corner, a thin part);
5. given the scan, so is a move where one smooth surface explains the
   scan's neighbourhood about as well as the two planes: the neighbours' RMS
   distance to the nearer plane must be below ``QUADRIC_RATIO`` times their
   RMS distance to a quadric height field fitted over their PCA plane, both
   with the scan's noise width taken out (:func:`selfsample.reference.noise_width`). A bore's wall, a
   fillet or a freeform face turns its normals by more than the split
   angle across a neighbourhood, but a quadric follows it within the noise,
   while across a crease (a V) it cannot; projecting such a face onto two
   planes and their line would cut a false crease into it.

6. given the scan, the point goes onto a fillet rather than the line where
   the scan shows one (unless it lies within ``tolerance`` of it already:
   each point's fillet is its own fit, so moving points that are on the
   round only jitters them): a round of radius r between the same two planes
   (:mod:`selfsample.fillets`) fits the scan's neighbourhood better than
   the sharp line. Each tested scan point gets a misfit for every radius in
   ``FILLET_SHARES`` of its neighbourhood's radius; the misfits are averaged
   over the ``FILLET_POOL`` nearest tested points (one edge has one radius,
   while what the noise fits at each point varies), and the best radius
   wins if it beats radius 0 by more than ``FILLET_EVIDENCE`` noise widths
   squared. The quadric test cannot refuse a fillet of about 1% (below):
   two planes fit it as well as they fit a crease, and projected onto them
   it became a false crease.

G rounds the creases it makes, so in its output a crease and a fillet of
1-2% of the diagonal look alike; the scan does not round them, so these
tests are made on the scan (``reference``): a point moves only if the scan's
neighbourhood at its nearest scan point passes them, and onto the fillet
that the scan shows there. Measured on noisy wedges
(20k points per unit area, k = 96), the ratio's median at noise 0.25% /
0.5% of the diagonal is 0.33 / 0.63 on a sharp crease, 0.41 / 0.69,
0.67 / 0.80 and 1.06 / 1.12 on fillets of radius 1, 2 and 4%, and
1.21 / 1.07 on a bore of radius 5%: a fillet of 1-2% is as sharp as the
noise lets anyone tell.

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

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from . import quadrics
from .events import Share, chunk_starts, within
from .fillets import Wedge, best_radius, misfit
from .fillets import project as onto_fillet
from .labels import estimate_normals
from .reference import Reference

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
#: Two planes must fit the neighbourhood this much better (RMS) than one quadric (None: no test).
QUADRIC_RATIO: float | None = 0.75
#: Fillet radii tried on the scan, as shares of its neighbourhood's radius (the first: a crease).
FILLET_SHARES = np.array([0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0, 1.2])
#: A fillet must fit the scan this much better than a crease (the likelihood-ratio
#: statistic of :func:`selfsample.fillets.best_radius`, on the pooled misfits) ...
FILLET_EVIDENCE = 0.0
#: ... pooled over this many nearest tested scan points (the ones along the same edge).
FILLET_POOL = 32
#: Queries per chunk: (CHUNK, K, 3) float64 gathers stay near 5 MB.
CHUNK = 2048
#: Points per nearest-point query of the scan test.
NEAREST_CHUNK = 65_536
#: Chunks between two progress reports.
PROGRESS_CHUNKS = 16


def project_to_creases(
    points: np.ndarray,
    which: np.ndarray,
    k: int | None = None,
    normal_k: int | None = None,
    reference: np.ndarray | None = None,
    on_progress: Callable[[float], None] | None = None,
    fillet: np.ndarray | None = None,
    tolerance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points and (N,) bool ``which`` -> (N, 3) points, and (N,) bool: moved.

    Only the points ``which`` selects move; every point supports the fits.
    ``k`` and ``normal_k`` default to :data:`K` and :data:`NORMAL_K`. A point
    whose fillet is within ``tolerance`` of it stays where it is. With
    the scan as ``reference``, only points whose nearest scan point sits on
    a crease of the scan move, onto the fillet the scan shows there (if
    any); ``fillet`` gives those (N,) radii directly (0: a sharp crease).
    """
    points = np.asarray(points, dtype=np.float64)
    out, moved = points.copy(), np.zeros(len(points), dtype=bool)
    k = min(K if k is None else k, len(points))
    normal_k = NORMAL_K if normal_k is None else normal_k
    if k < 2 * MIN_SIDE or not np.any(which):
        return out, moved
    fillet = np.zeros(len(points)) if fillet is None else np.asarray(fillet, dtype=np.float64)
    if reference is not None and len(reference) >= 2 * MIN_SIDE:
        on_crease, fillet = scan_creases(reference, points, k)
        which = np.asarray(which, dtype=bool) & on_crease
    for r in range(ROUNDS):
        queries = np.flatnonzero(np.asarray(which, dtype=bool) & ~moved)
        if len(queries) == 0:
            break
        report = None if on_progress is None else (lambda share, r=r: on_progress((r + share) / ROUNDS))
        done = _one_round(out, queries, fillet, k, normal_k, report, tolerance)
        moved[done] = True
    return out, moved


def scan_creases(
    scan: np.ndarray | Reference, points: np.ndarray, k: int = K, share: Share | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) bool: the scan's neighbourhood at each point's nearest scan point is
    two faces; and (N,) the radius of the fillet that joins them there (0: sharp)."""
    ref = Reference.of(scan)
    k, tree = min(k, len(ref)), ref.tree
    nearest = np.empty(len(points), dtype=np.int64)
    for start in chunk_starts(len(points), NEAREST_CHUNK, within(share, 0, 0.05)):
        nearest[start : start + NEAREST_CHUNK] = tree.query(points[start : start + NEAREST_CHUNK], k=1, workers=-1)[1]
    asked, back = np.unique(nearest, return_inverse=True)
    normals = ref.normals(within(share, 0.05, 0.2))
    scan, noise = ref.points, ref.noise
    ok, curves = np.zeros(len(asked), dtype=bool), np.zeros((len(asked), len(FILLET_SHARES)))
    radius = np.zeros(len(asked))
    for start in chunk_starts(len(asked), CHUNK, within(share, 0.25, 0.95)):
        q, rows = asked[start : start + CHUNK], slice(start, start + CHUNK)
        dist, idx = tree.query(scan[q], k=k, workers=-1)
        radius[rows] = dist[:, -1]
        ok[rows], curves[rows] = _scan_test(scan[q], scan[idx], normals[idx], radius[rows], noise)
    pooled = _pooled_fillet(scan[asked], ok, curves, radius, noise, within(share, 0.95, 1))
    return ok[back], pooled[back]


def _pooled_fillet(
    points: np.ndarray, ok: np.ndarray, curves: np.ndarray, radius: np.ndarray, noise: float, share: Share | None = None
) -> np.ndarray:
    """(Q,) fillet radii (0: sharp) of tested scan points, from their misfit curves
    (Q, S) over :data:`FILLET_SHARES` of their neighbourhood ``radius``, averaged
    over the :data:`FILLET_POOL` nearest points that passed (``ok``): along one
    edge the radius is one, while what noise fits at each point is not."""
    if not ok.any():
        return np.zeros(len(points))
    passed = np.flatnonzero(ok)
    tree, k = cKDTree(points[passed]), min(FILLET_POOL, len(passed))
    pooled = np.empty_like(curves)
    for start in chunk_starts(len(points), NEAREST_CHUNK, share):
        pool = passed[tree.query(points[start : start + NEAREST_CHUNK], k=k, workers=-1)[1]]
        pooled[start : start + NEAREST_CHUNK] = curves[pool.reshape(len(pool), -1)].mean(axis=1)
    fillet, evidence = best_radius(pooled, radius[:, None] * FILLET_SHARES[None], noise)
    return np.where(evidence > FILLET_EVIDENCE, fillet, 0.0)


def _one_round(
    points: np.ndarray,
    queries: np.ndarray,
    fillet: np.ndarray,
    k: int,
    normal_k: int,
    on_progress: Callable[[float], None] | None = None,
    tolerance: float = 0.0,
) -> np.ndarray:
    """Project ``queries`` (indices) of ``points`` in place, fits on the cloud as it
    was at the round's start; returns the indices that moved. ``on_progress``
    hears the share of the round done (the normals count as a tenth)."""
    support = points.copy()
    normals = estimate_normals(support, min(normal_k, len(support)))
    tree = cKDTree(support)
    done = []
    for start in range(0, len(queries), CHUNK):
        q = queries[start : start + CHUNK]
        dist, idx = tree.query(support[q], k=k, workers=-1)
        new, ok = _project(support[q], support[idx], normals[idx], dist[:, -1], fillet[q], tolerance)
        points[q[ok]] = new[ok]
        done.append(q[ok])
        if on_progress is not None and (start // CHUNK) % PROGRESS_CHUNKS == 0:
            on_progress(0.1 + 0.9 * (start + len(q)) / len(queries))
    return np.concatenate(done)


def _project(
    p: np.ndarray,
    nb: np.ndarray,
    nb_normals: np.ndarray,
    radius: np.ndarray,
    fillet: np.ndarray,
    tolerance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(Q, 3) points, (Q, K, 3) neighbours and their normals, (Q,) radii and
    fillet radii -> (Q, 3) projections and (Q,) bool: where the model holds.
    A point within ``tolerance`` of its fillet keeps its place."""
    planes, ok = _faces(nb, nb_normals)
    new = _onto_faces(p, *planes, LINE_SHARE * radius)
    rounded = fillet > 0
    if rounded.any():
        onto = onto_fillet(p[rounded], Wedge.of(*(x[rounded] for x in planes)), fillet[rounded])
        near = np.linalg.norm(onto - p[rounded], axis=1) <= tolerance
        new[rounded] = np.where(near[:, None], p[rounded], onto)
    return new, ok & (np.linalg.norm(new - p, axis=1) <= 0.5 * radius)


def _scan_test(
    p: np.ndarray, nb: np.ndarray, nb_normals: np.ndarray, radius: np.ndarray, noise: float
) -> tuple[np.ndarray, np.ndarray]:
    """(Q, 3) scan points, (Q, K, 3) their neighbours and normals, (Q,) radii ->
    (Q,) bool: two faces explain the neighbourhood better than one quadric, and
    (Q, S) the misfit of the fillets of :data:`FILLET_SHARES` of the radius
    between them."""
    planes, ok = _faces(nb, nb_normals)
    ok &= np.linalg.norm(_onto_faces(p, *planes, LINE_SHARE * radius) - p, axis=1) <= 0.5 * radius
    if QUADRIC_RATIO is not None:
        # Both fits carry the noise; what tells the models apart is the rest.
        two = np.maximum(_two_plane_rms(nb, *planes) ** 2 - noise**2, 0.0)
        quadric = np.maximum(quadrics.fit(nb).rms ** 2 - noise**2, 1e-24)
        ok &= np.sqrt(two / quadric) <= QUADRIC_RATIO
    return ok, misfit(nb, Wedge.of(*planes), radius[:, None] * FILLET_SHARES[None])


def _faces(
    nb: np.ndarray, nb_normals: np.ndarray
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """(Q, K, 3) neighbours and their normals -> the two faces' planes (origin,
    normal, origin, normal; each (Q, 3)) and (Q,) bool: both faces are there."""
    dir_a, dir_b = _two_directions(nb_normals)
    strict = np.cos(np.radians(STRICT_DEG))
    side_a = np.abs(np.einsum("qki,qi->qk", nb_normals, dir_a)) >= strict
    side_b = np.abs(np.einsum("qki,qi->qk", nb_normals, dir_b)) >= strict
    apart = np.abs(np.einsum("qi,qi->q", dir_a, dir_b)) <= np.cos(np.radians(SPLIT_DEG))
    ok = apart & (side_a.sum(1) >= MIN_SIDE) & (side_b.sum(1) >= MIN_SIDE)
    return (*_plane(nb, side_a), *_plane(nb, side_b)), ok


def _two_plane_rms(nb: np.ndarray, oa: np.ndarray, na: np.ndarray, ob: np.ndarray, nb_: np.ndarray) -> np.ndarray:
    """(Q,) RMS distance of each row's neighbours to the nearer of its two planes."""
    da = np.einsum("qki,qi->qk", nb - oa[:, None], na)
    db = np.einsum("qki,qi->qk", nb - ob[:, None], nb_)
    return np.sqrt(np.minimum(da**2, db**2).mean(axis=1))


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
