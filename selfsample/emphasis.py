"""Edge emphasis: keep synthesised points on sharp features more often (sharp mode's output draw).

Why: an edge is covered when an output point lies near every stretch of
it, and the network's output, though richer in edge points than the input,
still leaves stretches with a few points each (on the benchmark's fandisk,
an edge sample it misses has a median 7 output points within 1% of the
diagonal, one it covers 17). The faces need no more points than they have.
So sharp mode synthesises ``OVERSAMPLE`` times the points asked for and
draws the output without replacement, a point the sharp labels mark
``weight`` times as likely to be drawn as one they call flat: the same
synthesised cloud, re-balanced towards its edges, as the paper's target
subsets are (its p_T). A weight of 1 is a plain random draw.
"""

from __future__ import annotations

import numpy as np

from .events import Share
from .labels import label_points
from .params import Mode

#: Points synthesised per point kept when the weight is above 1.
OVERSAMPLE = 2.0


def edge_weighted_subset(
    points: np.ndarray, n_keep: int, weight: float, k: int, rng: np.random.Generator, share: Share | None = None
) -> np.ndarray:
    """``n_keep`` of ``points`` (N, 3), sharp-labelled ones ``weight`` times as likely to be kept.
    ``share`` hears the labelling's progress (about a minute at 4M points)."""
    if n_keep >= len(points):
        return points
    if len(points) < 3:  # too few to label: a plain draw
        return points[rng.choice(len(points), size=n_keep, replace=False)]
    sharp = label_points(points, Mode.sharp, min(k, len(points)), share=share)
    w = np.where(sharp, weight, 1.0)
    return points[rng.choice(len(points), size=n_keep, replace=False, p=w / w.sum())]
