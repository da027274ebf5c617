"""Read point scans (PLY, XYZ text, LAS/LAZ, E57, OBJ/OFF vertices) and write them (PLY, XYZ, LAS/LAZ,
E57) with errors a person can act on.

Every problem with an input file -- missing, empty, unknown format, ragged or
non-numeric rows, NaN/inf coordinates, too few or too many points, all
points identical, a truncated binary PLY -- raises :class:`ScanError`, whose
message names the file and the problem. Callers (CLI, worker, API) show that
message as it is, so it must never be a traceback or a parser's jargon.

The package is split by format, and callers import only from here:

* :mod:`selfsample.io.scan`    ``read_scan`` / ``write_scan`` / ``scan_format`` / ``detect_format``: pick the
  format (from the content first), check the result
* :mod:`selfsample.io.ply`     PLY through ``plyfile``, with declared sizes checked before anything is read
* :mod:`selfsample.io.xyz`     XYZ/CSV text through numpy: headers, comments, separators, normal columns
* :mod:`selfsample.io.las`     LAS/LAZ LiDAR through ``laspy`` (and ``lazrs`` for LAZ)
* :mod:`selfsample.io.e57`     E57 through ``pye57``: every scan merged, each pose applied; one scan written
* :mod:`selfsample.io.meshfile` OBJ and OFF meshes as vertex clouds (faces ignored), read-only
* :mod:`selfsample.io.cloud`   :class:`PointCloud`, :class:`ScanError` and the limits every scan must meet
* :mod:`selfsample.io.atomic`  the atomic write every format goes through

Writes are atomic: the data goes to a temporary file in the target directory
which is renamed over the target only once complete, so a crash or an error
never leaves a half-written scan (or a stray temporary file) behind.
"""

from __future__ import annotations

from selfsample.io.cloud import MAX_COORDINATE, MIN_POINTS, PointCloud, ScanError
from selfsample.io.ply import PLY_SUFFIXES
from selfsample.io.scan import (
    FORMATS,
    OUTPUT_FORMATS,
    attributes_for,
    detect_format,
    output_format,
    read_scan,
    scan_format,
    write_scan,
)
from selfsample.io.xyz import XYZ_SUFFIXES

__all__ = [
    "FORMATS",
    "OUTPUT_FORMATS",
    "MAX_COORDINATE",
    "MIN_POINTS",
    "PLY_SUFFIXES",
    "XYZ_SUFFIXES",
    "PointCloud",
    "ScanError",
    "attributes_for",
    "detect_format",
    "output_format",
    "read_scan",
    "scan_format",
    "write_scan",
]
