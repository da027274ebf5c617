"""Read and write point scans (PLY and XYZ text) with errors a person can act on.

Every problem with an input file -- missing, empty, unknown format, ragged or
non-numeric rows, NaN/inf coordinates, too few or too many points, all
points identical, a truncated binary PLY -- raises :class:`ScanError`, whose
message names the file and the problem. Callers (CLI, worker, API) show that
message as it is, so it must never be a traceback or a parser's jargon.

The package is split by format, and callers import only from here:

* :mod:`selfsample.io.scan`    ``read_scan`` / ``write_scan`` / ``scan_format``: pick the format, check the result
* :mod:`selfsample.io.ply`     PLY through ``plyfile``, with declared sizes checked before anything is read
* :mod:`selfsample.io.xyz`     XYZ/CSV text through numpy: headers, comments, separators, normal columns
* :mod:`selfsample.io.cloud`   :class:`PointCloud`, :class:`ScanError` and the limits every scan must meet
* :mod:`selfsample.io.atomic`  the atomic write both formats go through

Writes are atomic: the data goes to a temporary file in the target directory
which is renamed over the target only once complete, so a crash or an error
never leaves a half-written scan (or a stray temporary file) behind.
"""

from __future__ import annotations

from selfsample.io.cloud import MAX_COORDINATE, MIN_POINTS, PointCloud, ScanError
from selfsample.io.ply import PLY_SUFFIXES
from selfsample.io.scan import FORMATS, read_scan, scan_format, write_scan
from selfsample.io.xyz import XYZ_SUFFIXES

__all__ = [
    "FORMATS",
    "MAX_COORDINATE",
    "MIN_POINTS",
    "PLY_SUFFIXES",
    "XYZ_SUFFIXES",
    "PointCloud",
    "ScanError",
    "read_scan",
    "scan_format",
    "write_scan",
]
