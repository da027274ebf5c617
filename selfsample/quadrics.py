"""Quadric height fields: the scan's local smooth surface, and output points put back onto it.

A neighbourhood of K points is modelled as a height field over its PCA plane,
h = a u^2 + b uv + c v^2 + d u + e v + f, fitted by least squares (the
second-order jet of Cazals and Pouget, CGAL's jet fitting). The crease step
uses its residual to tell a smooth face from two planes
(:mod:`selfsample.creases`); the post-filter uses it to pull back points the
network threw off the surface.

Why the pull-back: where the output is neither flat nor on a crease that the
scan shows (a bore's rim, a fillet, a freeform face), the bilateral filter
smooths G's points against each other, so a point G placed a few noise widths
off the surface stays there. On the machined flange (one 150 s model), 2.5% of
those points lay more than 3 noise sigmas off the true surface after the filter,
and they were most of the output's outliers. The scan knows better: a point
farther than ``SIGMAS`` noise widths from the quadric of its ``K`` nearest scan
points goes onto that quadric. The allowance is the larger of the scan's noise
width and the quadric's own RMS residual, so where the quadric does not fit (a
neighbourhood across an edge) points are judged leniently rather than rounded.
On that model the output's outliers fell from 0.26% to 0.08% and its far share
from 0.14% to 0.04%, edge F 0.987 -> 0.989; on a filleted and a planar part the
far share halved, at 0.1-0.2 degree more sharp-region normal error.

Why three noise widths, not two: each moved point lands on its own fit, which
carries the scan's noise, so on a fillet or a bore (where the filter leaves more
points a little off) the pull-back roughens the surface it protects. One model
per family, the output stage rerun at 2 / 3 widths / without the pull-back: the
filleted L-bracket's curved-face normal error 7.17 / 6.33 / 6.33 deg (the
input's 6.40), the blob's spurious edge points 0.12% / 0.02% / 0.02%, the
flange's far share 0.025% / 0.043% / 0.075%. Chosen leave-one-family-out: with
any one of the five families held out, the other four pick 3 by their worst
criterion; the held-out family then scores as well or better than at 2, but for
the machined flange, 0.988 against 0.987 (its edge F; figures in docs/figures.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .events import Share, chunk_starts
from .reference import Reference

#: Scan points a quadric is fitted to (16 follows the noise more; 32 rounds bore rims).
K = 24
#: A point farther than this many noise widths off its quadric goes onto it.
SIGMAS = 3.0
#: Queries per chunk: (CHUNK, K, 6) float64 designs stay near 10 MB.
CHUNK = 8192


@dataclass(frozen=True)
class QuadricFit:
    """Q fitted height fields: each row's centre (Q, 3), PCA frame (Q, 3, 3; columns
    h, v, u), coefficients (Q, 6) of u^2, uv, v^2, u, v, 1, and RMS residual (Q,)."""

    centre: np.ndarray
    frame: np.ndarray
    coef: np.ndarray
    rms: np.ndarray

    def local(self, points: np.ndarray) -> np.ndarray:
        """(Q, 3) points -> (Q, 3) their (h, v, u) coordinates in each row's frame."""
        return np.einsum("qi,qij->qj", points - self.centre, self.frame)

    def height(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(Q,) the height field of each row at (u, v)."""
        return np.einsum("qj,qj->q", _design(u, v), self.coef)

    def foot(self, points: np.ndarray) -> np.ndarray:
        """(Q, 3) points moved along each row's PCA normal onto its height field."""
        h, v, u = self.local(points).T
        local = np.stack([self.height(u, v), v, u], axis=1)
        return self.centre + np.einsum("qj,qij->qi", local, self.frame)


def fit(nb: np.ndarray) -> QuadricFit:
    """(Q, K, 3) neighbourhoods -> their least-squares quadric height fields."""
    centre = nb.mean(axis=1)
    centred = nb - centre[:, None]
    frame = np.linalg.eigh(centred.transpose(0, 2, 1) @ centred)[1]  # columns: h, v, u
    local = centred @ frame
    h, v, u = local[..., 0], local[..., 1], local[..., 2]
    design = _design(u, v)  # (Q, K, 6)
    gram = design.transpose(0, 2, 1) @ design + 1e-12 * np.eye(6)
    coef = np.linalg.solve(gram, design.transpose(0, 2, 1) @ h[..., None])[..., 0]
    resid = h - np.einsum("qkj,qj->qk", design, coef)
    return QuadricFit(centre, frame, coef, np.sqrt((resid**2).mean(axis=1)))


def _design(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([u * u, u * v, v * v, u, v, np.ones_like(u)], axis=-1)


def onto_scan(
    points: np.ndarray,
    scan: np.ndarray | Reference,
    noise: float,
    k: int = K,
    sigmas: float | None = None,
    share: Share | None = None,
) -> np.ndarray:
    """(M, 3) points, each put onto the quadric of its ``k`` nearest ``scan`` points
    when it lies more than ``sigmas`` (default :data:`SIGMAS`) x max(``noise``, the
    fit's RMS) off it."""
    sigmas = SIGMAS if sigmas is None else sigmas
    points = np.asarray(points, dtype=np.float64)
    out = points.copy()
    if len(points) == 0 or len(scan) < 6:
        return out
    ref = Reference.of(scan)
    k = min(k, len(ref))
    for start in chunk_starts(len(points), CHUNK, share):
        y = points[start : start + CHUNK]
        quadric = fit(ref.points[ref.tree.query(y, k=k, workers=-1)[1]])
        h, v, u = quadric.local(y).T
        off = np.abs(h - quadric.height(u, v)) > sigmas * np.maximum(quadric.rms, noise)
        out[start : start + CHUNK][off] = quadric.foot(y)[off]
    return out
