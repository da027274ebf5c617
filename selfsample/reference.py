"""The scan as the post-filter's reference: its points, one kd-tree, its normals and noise width.

Every step of the post-filter that checks the output against the scan (the
sheet guard, the crease test, the pull-back onto the scan's surface) needs the
same kd-tree over the scan, and two of them its PCA normals over the same 16
neighbours. Built once and shared, a 2M-point scan pays for one tree and one
normal estimate instead of four trees and two estimates.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from .events import Share
from .labels import estimate_normals

#: Neighbours of the scan's own normals and of its noise width.
NORMAL_K = 16
#: Points whose neighbourhoods give the scan's noise width (a deterministic subsample).
NOISE_SAMPLES = 20_000


class Reference:
    """A scan of N points; its tree and noise width are made on first use, its normals by :meth:`normals`."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.asarray(points, dtype=np.float64)
        self._normals: np.ndarray | None = None

    @classmethod
    def of(cls, scan: np.ndarray | Reference) -> Reference:
        """``scan`` itself when it is already a reference, else a new one over its points."""
        return scan if isinstance(scan, Reference) else cls(scan)

    def __len__(self) -> int:
        return len(self.points)

    @cached_property
    def tree(self) -> cKDTree:
        return cKDTree(self.points)

    @cached_property
    def noise(self) -> float:
        """The scan's :func:`noise_width`."""
        return noise_width(self.points, self.tree)

    def normals(self, share: Share | None = None) -> np.ndarray:
        """(N, 3) unoriented PCA normals over the 16 nearest scan points; ``share`` hears
        their estimate, or only its end when an earlier step made them."""
        if self._normals is None:
            self._normals = estimate_normals(self.points, min(NORMAL_K, len(self)), share)
        elif share is not None:
            share(1.0)
        return self._normals


def noise_width(points: np.ndarray, tree: cKDTree | None = None) -> float:
    """The cloud's noise: the median RMS distance of its points to the PCA plane of
    their 16 nearest points (mostly set by the flat faces; a little under the
    true noise: 0.0021 and 0.0037 for Gaussian noise of 0.0025 and 0.005).
    ``tree``: one already built over ``points``."""
    points = np.asarray(points, dtype=np.float64)
    sample = points[:: max(1, len(points) // NOISE_SAMPLES)]
    k = min(NORMAL_K, len(points))
    tree = cKDTree(points) if tree is None else tree
    nb = points[tree.query(sample, k=k, workers=-1)[1]]
    nb = nb - nb.mean(axis=1, keepdims=True)
    smallest = np.linalg.eigvalsh(nb.transpose(0, 2, 1) @ nb)[:, 0]
    return float(np.median(np.sqrt(np.maximum(smallest, 0.0) / k)))
