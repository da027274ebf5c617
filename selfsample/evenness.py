"""Evening out the density of a synthesised cloud (sparse mode's last step).

Balanced training moves points towards the sparse regions, but within a
time budget of minutes it only narrows the density gap; the paper's spot
figure (density IQR 2.5x tighter than the input's) needs far more
training than a CPU worker gets. So sparse mode synthesises several times
the points asked for and keeps one point per cell of a voxel grid whose
cell size is chosen (by bisection) so that just over ``n_keep`` cells are
occupied; the surplus is dropped at random. Every occupied cell then holds
one point whatever its neighbourhood's density, so the kept cloud is evenly
dense wherever the synthesised one reached. The reference code's
inference offers the same voxel downsampling to a target count.

Why a grid and not a keep-probability of 1/density: the network maps an
input point to nearly the same place in every subset it appears in, so a
heavily oversampled cloud is made of tight clumps whose k-NN density
estimate is noise. Measured on the benchmark's spot (90 s of training,
input IQR / output IQR): 1/density 1.79 at 2x, 1.78 at 3x and 1.66 at 5x
oversampling; the grid 1.73, 2.19 and 2.60.
"""

from __future__ import annotations

import numpy as np

from .events import Share

#: Bisection steps on the cell size: the count is then within a hair of n_keep.
STEPS = 40


#: Bits of a cell's key per axis: the bisection's smallest cell (a millionth of the
#: span) leaves fewer than 2**20 cells along an axis.
KEY_BITS = 21


def occupied_cells(points: np.ndarray, origin: np.ndarray, size: float) -> np.ndarray:
    """Index of the first point in each occupied cell of side ``size``, in the
    cells' lexicographic order. The three cell coordinates are packed into one
    integer: a 1-D unique sorts several times faster than one over rows."""
    cells = np.floor((points - origin) / size).astype(np.int64)
    if cells.size and (cells.min() < 0 or cells.max() >= 1 << KEY_BITS):
        return np.unique(cells, axis=0, return_index=True)[1]
    keys = (cells[:, 0] << (2 * KEY_BITS)) | (cells[:, 1] << KEY_BITS) | cells[:, 2]
    return np.unique(keys, return_index=True)[1]


def even_subset(points: np.ndarray, n_keep: int, rng: np.random.Generator, share: Share | None = None) -> np.ndarray:
    """``n_keep`` of ``points`` (pass several times more), one per voxel.
    ``share`` hears the bisection's progress."""
    if n_keep >= len(points):
        return points
    shuffled = points[rng.permutation(len(points))]  # so the point kept per cell is random
    origin = shuffled.min(axis=0)
    span = float((shuffled.max(axis=0) - origin).max()) or 1.0
    small, large = span * 1e-6, span  # small: every point its own cell
    for step in range(STEPS):
        if share is not None:
            share(step / STEPS)
        size = np.sqrt(small * large)
        if len(occupied_cells(shuffled, origin, size)) > n_keep:
            small = size
        else:
            large = size
    kept = shuffled[occupied_cells(shuffled, origin, small)]
    if len(kept) < n_keep:  # duplicates only: top up at random
        return shuffled[:n_keep]
    return kept[rng.choice(len(kept), size=n_keep, replace=False)]
