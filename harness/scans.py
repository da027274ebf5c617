"""Scan files built in memory, for the readers' tests and the fuzz corpus."""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def las_bytes(
    points: np.ndarray,
    *,
    scale: float = 0.001,
    offset: Sequence[float] = (0.0, 0.0, 0.0),
    compressed: bool = False,
    fields: Mapping[str, np.ndarray] | None = None,
) -> bytes:
    """A LAS 1.4 file (point format 3) of ``points``, or LAZ when ``compressed``,
    written by laspy itself; ``fields`` sets point format 3's own (``red``,
    ``intensity``, ``classification``, ...)."""
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.4")
    header.scales = np.full(3, scale)
    header.offsets = np.asarray(offset, dtype=np.float64)
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    for name, values in (fields or {}).items():
        las[name] = values
    body = io.BytesIO()
    las.write(body, do_compress=compressed)
    return body.getvalue()


def write_las(
    path: Path,
    points: np.ndarray,
    *,
    offset: Sequence[float] = (0.0, 0.0, 0.0),
    compressed: bool = False,
    fields: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """``las_bytes`` written to ``path``."""
    path.write_bytes(las_bytes(points, offset=offset, compressed=compressed, fields=fields))
    return path
