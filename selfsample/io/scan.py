"""``read_scan`` / ``write_scan``: one entry for every format, and the checks every scan meets.

A scan is read as ``fmt`` when given, else as its content says
(:func:`detect_format`: the magic bytes of PLY, LAS/LAZ and E57, an OFF
header, OBJ ``v`` lines), else as its extension says, else as XYZ text. It
is written as its extension (or ``fmt``) says: PLY, XYZ, LAS, LAZ or E57
(OBJ and OFF are read-only), each with the attributes it can hold. The format's own module reads or writes it, and this
one holds both directions to the same rules (a readable regular file in,
finite (N, 3) arrays out), so the callers never need to know which format
they hold.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from selfsample.io.cloud import MIN_POINTS, PointCloud, ScanError, as_xyz_array, check_points
from selfsample.io.e57 import E57_ATTRIBUTES, E57_MAGIC, E57_SUFFIXES, read_e57, write_e57
from selfsample.io.las import LAS_MAGIC, LAS_SUFFIXES, LAZ_SUFFIXES, is_compressed, read_las, write_las
from selfsample.io.meshfile import OBJ_SUFFIXES, OFF_SUFFIXES, is_obj_vertex, is_off_header, read_obj, read_off
from selfsample.io.ply import PLY_SUFFIXES, read_ply, write_ply
from selfsample.io.xyz import XYZ_SUFFIXES, read_xyz, write_xyz

_READERS: dict[str, Callable[[Path, int | None], PointCloud]] = {
    "ply": read_ply,
    "xyz": read_xyz,
    "las": read_las,
    "laz": read_las,
    "e57": read_e57,
    "obj": read_obj,
    "off": read_off,
}
FORMATS = tuple(_READERS)
"""The formats a scan is read in; written are :data:`OUTPUT_FORMATS` only."""
OUTPUT_FORMATS = ("ply", "xyz", "las", "laz", "e57")

_SUFFIXES: dict[str, tuple[str, ...]] = {
    "ply": PLY_SUFFIXES,
    "xyz": XYZ_SUFFIXES,
    "las": LAS_SUFFIXES,
    "laz": LAZ_SUFFIXES,
    "e57": E57_SUFFIXES,
    "obj": OBJ_SUFFIXES,
    "off": OFF_SUFFIXES,
}
_SNIFF_BYTES = 4096


def read_scan(
    path: str | os.PathLike[str],
    *,
    fmt: str | None = None,
    max_points: int | None = None,
    min_points: int = MIN_POINTS,
) -> PointCloud:
    """Read a scan in any of :data:`FORMATS`; ``fmt`` overrides the format its content and name imply."""
    path = Path(path)
    if fmt is not None:
        scan_format(path, fmt)  # an unknown fmt is the caller's mistake, before the file's
    if not path.exists():
        raise ScanError(f"{path.name}: no such file")
    if not path.is_file():
        raise ScanError(f"{path.name}: not a regular file")
    if path.stat().st_size == 0:
        raise ScanError(f"{path.name}: the file is empty")
    try:
        reader = _READERS[detect_format(path, fmt)]
        cloud = reader(path, max_points)
    except OSError as exc:  # permission denied, I/O error: not the user's data at fault, still clear
        raise ScanError(f"{path.name}: cannot read the file ({exc.strerror or exc})") from None
    check_points(path.name, cloud.points, min_points, max_points)
    return cloud


def scan_format(path: str | os.PathLike[str], fmt: str | None = None) -> str:
    """The format (one of :data:`FORMATS`) a path's name (or the explicit ``fmt``) says; unknown -> ScanError."""
    if fmt is not None:
        kind = fmt.lower().lstrip(".")
        for name, suffixes in _SUFFIXES.items():
            if kind == name or "." + kind in suffixes:
                return name
        raise ScanError(f"unknown scan format {fmt!r}: use one of {', '.join(FORMATS)}")
    by_name = _format_of_name(Path(path).name)
    if by_name is None:
        known = ", ".join(s for suffixes in _SUFFIXES.values() for s in suffixes)
        shown = Path(path).suffix.lower() or "no extension"
        raise ScanError(f"{Path(path).name}: unknown scan format ({shown}); expected one of {known}")
    return by_name


def detect_format(path: str | os.PathLike[str], fmt: str | None = None, *, name: str | None = None) -> str:
    """The format to read an existing file as: ``fmt`` if given, else the content's, else the name's, else XYZ.

    The content decides first: PLY's ``ply``, LAS/LAZ's ``LASF`` (LAZ when
    the point format says compressed) and E57's ``ASTM-E57`` magic bytes, an
    OFF header line, OBJ's ``v x y z`` lines. A file none of those fit is read
    as its ``name`` (the path's own by default) says; with an unknown
    extension, text is read as XYZ and anything else is refused.
    """
    if fmt is not None:
        return scan_format(path, fmt)
    path = Path(path)
    shown = name or path.name
    with open(path, "rb") as stream:
        head = stream.read(_SNIFF_BYTES)
    if head.startswith((b"ply\n", b"ply\r")):
        return "ply"
    if head.startswith(LAS_MAGIC):
        return "laz" if is_compressed(head) else "las"
    if head.startswith(E57_MAGIC):
        return "e57"
    text = head.decode("utf-8", errors="replace")
    lines = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    if lines and is_off_header(lines[0]):
        return "off"
    if any(is_obj_vertex(line) for line in lines):
        return "obj"
    by_name = _format_of_name(shown)
    if by_name is not None:
        return by_name
    if b"\0" not in head:
        return "xyz"
    known = ", ".join(s for suffixes in _SUFFIXES.values() for s in suffixes)
    suffix = Path(shown).suffix.lower() or "no extension"
    raise ScanError(f"{shown}: unknown scan format ({suffix}, and its content is none of {known})")


def output_format(path: str | os.PathLike[str], fmt: str | None = None) -> str:
    """The format a scan is written in, one of :data:`OUTPUT_FORMATS`, from ``fmt`` or the name; else a ScanError."""
    kind = scan_format(path, fmt)
    if kind not in OUTPUT_FORMATS:
        allowed = ", ".join(f".{k}" for k in OUTPUT_FORMATS)
        raise ScanError(f"cannot write {Path(path).name}: {kind} is read-only here; write one of {allowed}")
    return kind


def _format_of_name(name: str) -> str | None:
    suffix = Path(name).suffix.lower()
    return next((kind for kind, suffixes in _SUFFIXES.items() if suffix in suffixes), None)


def write_scan(
    path: str | os.PathLike[str],
    points: np.ndarray,
    normals: np.ndarray | None = None,
    *,
    fmt: str | None = None,
    ascii: bool = False,
    extra: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write points (and normals, and per-point attributes) atomically.

    PLY is binary little endian unless ``ascii``; coordinates are written as
    doubles so the output keeps the input's units and precision exactly, and
    every attribute is a vertex property. LAS/LAZ hold them all too
    (:mod:`selfsample.io.las`), E57 only colour and intensity. XYZ holds
    x y z (and nx ny nz when normals are given) only: attributes for it are
    refused, so none is dropped unsaid (:func:`attributes_for` picks what a
    format holds).
    """
    path = Path(path)
    kind = output_format(path, fmt)
    points = as_xyz_array("points", points)
    if normals is not None:
        normals = as_xyz_array("normals", normals)
        if normals.shape[0] != points.shape[0]:
            raise ScanError(f"cannot write {path.name}: {normals.shape[0]} normals for {points.shape[0]} points")
    for key, values in (extra or {}).items():
        if np.shape(values) != (points.shape[0],):
            raise ScanError(
                f"cannot write {path.name}: property {key!r} has shape {np.shape(values)}, "
                f"expected ({points.shape[0]},)"
            )
    if kind == "xyz" and extra:
        raise ScanError(f"cannot write {path.name}: XYZ text holds no extra properties; write a .ply")
    if kind == "ply":
        write_ply(path, points, normals, extra or {}, ascii)
    elif kind in ("las", "laz"):
        write_las(path, points, normals, extra or {}, compress=kind == "laz")
    elif kind == "e57":
        write_e57(path, points, extra or {})
    else:
        write_xyz(path, points, normals)
    return path


def attributes_for(kind: str, attributes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The attributes a format holds: all in PLY and LAS/LAZ, colour and intensity in E57, none in XYZ."""
    if kind in ("ply", "las", "laz"):
        return dict(attributes)
    if kind == "e57":
        return {k: v for k, v in attributes.items() if k in E57_ATTRIBUTES}
    return {}
