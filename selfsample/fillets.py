"""Plane-arc-plane: two faces joined by a round of radius r, the crease step's
model where a scan shows a fillet rather than a sharp edge.

Why: a machined or moulded part rounds many of its edges at 1-5% of its
diagonal, and at scan noise a neighbourhood of a 1% fillet looks like two
planes (the scan's crease test cannot refuse it: :mod:`selfsample.creases`).
Projected onto two planes and their line, such a fillet becomes a false
crease: the normals of its points turn by up to half the faces' angle. A
round of the right radius between the same two planes follows it, and a
radius of 0 is the crease itself, so one fit tells the two apart and the
projection can follow either.

The geometry lives in the cross-section perpendicular to the planes' line,
in a frame (``e1``, ``e2``) whose origin is on the line: face a is the ray
``(0, s)``, ``s > 0``, with normal ``e1`` pointing into the wedge that holds
both faces; face b is the ray ``s (sin phi, cos phi)`` with normal
``(-cos phi, sin phi)``, where ``phi`` is the angle between the faces. The
round of radius r has its centre at distance r from both planes, inside the
wedge, and touches each face at ``t = r (1 + cos phi) / sin phi`` from the line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Wedge:
    """Two fitted faces, batched: every field has a leading (Q,) axis."""

    e1: np.ndarray  #: (Q, 3) face a's unit normal, pointing into the wedge
    e2: np.ndarray  #: (Q, 3) face a's direction away from the line
    origin: np.ndarray  #: (Q, 3) a point of the line
    cos_phi: np.ndarray  #: (Q,) cosine of the angle between the faces
    sin_phi: np.ndarray  #: (Q,)

    @classmethod
    def of(cls, oa: np.ndarray, na: np.ndarray, ob: np.ndarray, nb: np.ndarray) -> Wedge:
        """From two planes (origin, unit normal), each (Q, 3), whose origins are
        points of their own faces (the faces' centroids): that fixes which half of
        each plane is the face."""
        e1 = na * _sign(np.einsum("qi,qi->q", ob - oa, na))[:, None]
        into_b = nb * _sign(np.einsum("qi,qi->q", oa - ob, nb))[:, None]
        e2 = into_b - np.einsum("qi,qi->q", e1, into_b)[:, None] * e1
        e2 /= np.maximum(np.linalg.norm(e2, axis=1), 1e-12)[:, None]
        # The line: oa + s e2 on plane b.
        s = np.einsum("qi,qi->q", into_b, ob - oa) / _nonzero(np.einsum("qi,qi->q", into_b, e2))
        cos_phi = np.clip(-np.einsum("qi,qi->q", e1, into_b), -1.0, 1.0)
        sin_phi = np.sqrt(np.maximum(1.0 - cos_phi**2, 1e-12))
        return cls(e1, e2, oa + s[:, None] * e2, cos_phi, sin_phi)

    def section(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Q, ..., 3) points -> their (Q, ...) cross-section coordinates along e1 and e2."""
        rel = points - self.origin.reshape(len(self.origin), *([1] * (points.ndim - 2)), 3)
        return np.einsum("q...i,qi->q...", rel, self.e1), np.einsum("q...i,qi->q...", rel, self.e2)

    def tangent(self, radius: np.ndarray) -> np.ndarray:
        """Where a round of ``radius`` (Q, ...) touches each face, from the line."""
        return radius * _expand((1.0 + self.cos_phi) / self.sin_phi, radius)


def distances(points: np.ndarray, wedge: Wedge, radii: np.ndarray) -> np.ndarray:
    """(Q, K, 3) points, (Q, R) radii -> (Q, R, K) distances to each plane-arc-plane."""
    u, v = wedge.section(points)
    closest = _closest(u[:, None], v[:, None], wedge, radii[..., None])
    return np.hypot(u[:, None] - closest[0], v[:, None] - closest[1])


def project(points: np.ndarray, wedge: Wedge, radius: np.ndarray) -> np.ndarray:
    """(Q, 3) points, (Q,) radii -> (Q, 3): each point's closest point on its
    plane-arc-plane (radius 0: on a face, or on the line where the point lies
    outside the wedge)."""
    u, v = wedge.section(points)
    cu, cv = _closest(u, v, wedge, radius)
    return points + (cu - u)[:, None] * wedge.e1 + (cv - v)[:, None] * wedge.e2


def misfit(points: np.ndarray, wedge: Wedge, radii: np.ndarray) -> np.ndarray:
    """(Q, K, 3) neighbours, (Q, R) candidate radii -> (Q, R) their summed squared
    distances to each plane-arc-plane.

    The same distances as :func:`distances`, in squared form from the
    section coordinates computed once: each face's squared distance is the
    squared distance to its plane plus the squared overshoot past its
    tangent point, and the arc's is (distance to its centre - r) squared
    where the point faces the arc. One radius at a time: the working set
    stays at a few (Q, K) arrays. (The crease test's costliest step at scan
    size: this form is 7.5x faster than taking each closest point.)"""
    u, v = wedge.section(points)
    cos, sin = wedge.cos_phi[:, None], wedge.sin_phi[:, None]
    to_a = u**2  # squared distances to face a's plane ...
    along_b = u * sin + v * cos
    to_b = (u * cos - v * sin) ** 2  # ... and to face b's
    columns = []
    for j in range(radii.shape[1]):
        r = radii[:, j : j + 1]
        t = wedge.tangent(r)
        d2 = np.minimum(to_a + np.minimum(v - t, 0.0) ** 2, to_b + np.minimum(along_b - t, 0.0) ** 2)
        du, dv = u - r, v - t
        beta = -dv / sin
        on_arc = (beta >= 0) & (-du + beta * cos >= 0) & (r > 0)
        d2 = np.where(on_arc, np.minimum(d2, (np.hypot(du, dv) - r) ** 2), d2)
        columns.append(d2.sum(axis=1))
    return np.stack(columns, axis=1)


def best_radius(misfit: np.ndarray, radii: np.ndarray, noise: float) -> tuple[np.ndarray, np.ndarray]:
    """(Q, R) misfits of (Q, R) candidate radii (the first 0) -> (Q,) the radius
    that fits best, and (Q,) how much better than the sharp crease (radius 0)
    it fits, in units of the ``noise`` width squared. With Gaussian noise that
    is the likelihood-ratio statistic of "a fillet" against "a crease", so one
    threshold holds at every noise level."""
    best = misfit.argmin(axis=1)
    rows = np.arange(len(misfit))
    return radii[rows, best], (misfit[:, 0] - misfit[rows, best]) / max(noise, 1e-12) ** 2


def _closest(u: np.ndarray, v: np.ndarray, w: Wedge, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point, in section coordinates, of the round ``r`` and its two faces
    to each (u, v); shapes broadcast against the wedge's leading axis."""
    cos, sin = _expand(w.cos_phi, u), _expand(w.sin_phi, u)
    t = w.tangent(r)
    # Face a beyond the tangent point, and face b.
    a_u, a_v = np.zeros_like(u), np.maximum(v, t)
    s_b = np.maximum(u * sin + v * cos, t)
    b_u, b_v = s_b * sin, s_b * cos
    # The round: centre (r, t); it spans the directions -e1 and -(face b's normal).
    du, dv = u - r, v - t
    beta = -dv / sin
    alpha = -du + beta * cos
    norm = np.maximum(np.hypot(du, dv), 1e-12)
    on_arc = (alpha >= 0) & (beta >= 0) & (r > 0)
    arc_u, arc_v = r + r * du / norm, t + r * dv / norm
    best_u, best_v = a_u, a_v
    d_best = np.hypot(u - a_u, v - a_v)
    for cu, cv, valid in ((b_u, b_v, True), (arc_u, arc_v, on_arc)):
        d = np.where(valid, np.hypot(u - cu, v - cv), np.inf)
        closer = d < d_best
        best_u, best_v, d_best = np.where(closer, cu, best_u), np.where(closer, cv, best_v), np.where(closer, d, d_best)
    return best_u, best_v


def _expand(per_row: np.ndarray, like: np.ndarray) -> np.ndarray:
    """(Q,) -> (Q, 1, ...) to broadcast against ``like``'s trailing axes."""
    return per_row.reshape(len(per_row), *([1] * (np.ndim(like) - 1)))


def _sign(x: np.ndarray) -> np.ndarray:
    return np.where(x < 0, -1.0, 1.0)


def _nonzero(x: np.ndarray) -> np.ndarray:
    return np.where(np.abs(x) < 1e-12, 1e-12, x)
