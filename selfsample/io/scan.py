"""``read_scan`` / ``write_scan``: one entry for every format, and the checks every scan meets.

The format comes from ``fmt`` or the file's extension; the format's own
module reads or writes it, and this one holds both directions to the same
rules (a readable regular file in, finite (N, 3) arrays out), so the
callers never need to know which format they hold.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from selfsample.io.cloud import MIN_POINTS, PointCloud, ScanError, as_xyz_array, check_points
from selfsample.io.ply import PLY_SUFFIXES, read_ply, write_ply
from selfsample.io.xyz import XYZ_SUFFIXES, read_xyz, write_xyz

FORMATS = ("ply", "xyz")


def read_scan(
    path: str | os.PathLike[str],
    *,
    fmt: str | None = None,
    max_points: int | None = None,
    min_points: int = MIN_POINTS,
) -> PointCloud:
    """Read a PLY or XYZ scan; ``fmt`` overrides the format the extension implies."""
    path = Path(path)
    kind = scan_format(path, fmt)
    if not path.exists():
        raise ScanError(f"{path.name}: no such file")
    if not path.is_file():
        raise ScanError(f"{path.name}: not a regular file")
    if path.stat().st_size == 0:
        raise ScanError(f"{path.name}: the file is empty")
    reader = read_ply if kind == "ply" else read_xyz
    try:
        cloud = reader(path, max_points)
    except OSError as exc:  # permission denied, I/O error: not the user's data at fault, still clear
        raise ScanError(f"{path.name}: cannot read the file ({exc.strerror or exc})") from None
    check_points(path.name, cloud.points, min_points, max_points)
    return cloud


def scan_format(path: str | os.PathLike[str], fmt: str | None = None) -> str:
    """'ply' or 'xyz' for a path (or the explicit ``fmt``); unknown -> ScanError."""
    if fmt is not None:
        kind = fmt.lower().lstrip(".")
        if kind in FORMATS:
            return kind
        if "." + kind in XYZ_SUFFIXES:
            return "xyz"
        raise ScanError(f"unknown scan format {fmt!r}: use ply or xyz")
    suffix = Path(path).suffix.lower()
    if suffix in PLY_SUFFIXES:
        return "ply"
    if suffix in XYZ_SUFFIXES:
        return "xyz"
    known = ", ".join(PLY_SUFFIXES + XYZ_SUFFIXES)
    shown = suffix or "no extension"
    raise ScanError(f"{Path(path).name}: unknown scan format ({shown}); expected one of {known}")


def write_scan(
    path: str | os.PathLike[str],
    points: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    fmt: str | None = None,
    ascii: bool = False,
    extra: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write points (and normals, and extra per-vertex PLY properties) atomically.

    PLY is binary little endian unless ``ascii``; coordinates are written as
    doubles so the output keeps the input's units and precision exactly.
    XYZ holds x y z (and nx ny nz when normals are given) only.
    """
    path = Path(path)
    kind = scan_format(path, fmt)
    points = as_xyz_array("points", points)
    if normals is not None:
        normals = as_xyz_array("normals", normals)
        if normals.shape[0] != points.shape[0]:
            raise ScanError(f"cannot write {path.name}: {normals.shape[0]} normals for {points.shape[0]} points")
    if kind == "xyz" and extra:
        raise ScanError(f"cannot write {path.name}: XYZ text holds no extra properties; write a .ply")
    if kind == "ply":
        write_ply(path, points, normals, extra or {}, ascii)
    else:
        write_xyz(path, points, normals)
    return path
