"""What a scan is once read, and the checks every scan meets whatever its format.

The limits live here, not in the readers, so a PLY and an XYZ file with the
same points are accepted or refused with the same message.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

MIN_POINTS = 100
"""Fewer points than this cannot give kNN normals, labels and two disjoint subsets."""

MAX_COORDINATE = 1e30
"""Larger coordinates overflow the engine's float arithmetic (squares pass 1e308); no unit needs them."""


class ScanError(ValueError):
    """An input or output scan is unusable; the message says why, for a person."""


@dataclass
class PointCloud:
    """A scan's points, in the file's own coordinates and units.

    ``normals`` are kept when the file carried them (PLY ``nx ny nz``, or XYZ
    columns 4-6 that are unit vectors); the labelling re-estimates its own.
    ``scans`` is how many scans the file held and the reader merged into
    ``points`` (an E57 file can hold several, each with its own pose); every
    other format holds one. ``attributes`` are the per-point fields the file
    carried besides position and normal, each an (N,) array under a PLY-style
    name: ``red``, ``green``, ``blue`` (colour), ``intensity``, ``classification``,
    or the file's own name for any other scalar field.
    """

    points: np.ndarray  # (N, 3) float64
    normals: np.ndarray | None = None  # (N, 3) float64
    scans: int = 1
    attributes: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.points.shape[0])


def check_points(name: str, points: np.ndarray, min_points: int, max_points: int | None) -> None:
    """Refuse a read cloud the engine cannot use: empty, too small or large, huge or no extent."""
    n = points.shape[0]
    if n == 0:
        raise ScanError(f"{name}: the file contains no points")
    if max_points is not None and n > max_points:
        raise ScanError(f"{name}: {n} points is more than the maximum of {max_points}")
    if n < min_points:
        raise ScanError(f"{name}: only {n} points; at least {min_points} are needed")
    extent = float(np.ptp(points, axis=0).max())
    magnitude = float(np.abs(points).max())
    if not np.isfinite(extent) or magnitude > MAX_COORDINATE:
        raise ScanError(
            f"{name}: coordinates as large as {magnitude:.3g} are beyond any scan's range "
            f"(at most {MAX_COORDINATE:g} in the file's units)"
        )
    if extent <= 1e-12 * max(1.0, magnitude):
        raise ScanError(f"{name}: all {n} points are identical (the scan has no extent)")


def check_finite(name: str, points: np.ndarray, where: Callable[[int], str]) -> None:
    """Refuse NaN/inf coordinates, naming the first one as ``where`` (its row) says the file counts."""
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        count = int((~finite).sum())
        raise ScanError(f"{name}: {count} point(s) have NaN or infinite coordinates (first at {where(bad)})")


def as_xyz_array(what: str, values: np.ndarray) -> np.ndarray:
    """``values`` as finite (N, 3) doubles for a writer, else a ScanError saying what is wrong."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ScanError(f"cannot write {what} of shape {array.shape}: expected (N, 3)")
    if not np.isfinite(array).all():
        raise ScanError(f"cannot write {what}: {int((~np.isfinite(array)).any(axis=1).sum())} rows are NaN or infinite")
    return array
