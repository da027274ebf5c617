"""The bounded previews of a cloud for a browser's 3D view: one sample, wherever it is made.

The worker stores ``preview_input.ply`` / ``preview_result.ply`` (at most
:data:`worker.keys.PREVIEW_POINTS` points) with a job's results, and the API's
preview route (:mod:`service.routes.preview`) samples a scan or those files
again for the count a client asks for. Both pick their points with
:func:`subsample`: seeded, so the same cloud always gives the same preview,
and in file order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from selfsample.io import write_scan
from worker.keys import PREVIEW_POINTS

SAMPLE_SEED = 0
"""The preview sample's seed: the same cloud, the same points."""


def subsample(n: int, limit: int) -> np.ndarray:
    """Indices of a seeded uniform sample (all of them when n <= limit), in file order."""
    if n <= limit:
        return np.arange(n)
    return np.sort(np.random.default_rng(SAMPLE_SEED).choice(n, limit, replace=False))


def write_preview(path: Path, points: np.ndarray, labels: np.ndarray | None, limit: int = PREVIEW_POINTS) -> Path:
    """A PLY of at most ``limit`` of ``points`` (with their ``label``, when given)."""
    keep = subsample(points.shape[0], limit)
    extra = {"label": np.asarray(labels, bool)[keep]} if labels is not None else None
    return write_scan(path, points[keep], extra=extra)
