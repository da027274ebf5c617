"""PLY scans, through ``plyfile``, guarded against headers that lie.

plyfile reads binary PLY of 1M points in ~10 ms and exposes every vertex
property, which trimesh hides in raw metadata. It also believes a header:
it allocates what the header declares and reads every element, so the
reader here bounds the header's length and every declared count by the
bytes in the file, and reads only the elements up to the vertices.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import plyfile

from selfsample.io.atomic import atomic_write
from selfsample.io.cloud import PointCloud, ScanError, check_finite

PLY_SUFFIXES = (".ply",)

_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_RESERVED_NAMES = {"x", "y", "z", "nx", "ny", "nz"}
_HEADER_LIMIT = 64 * 1024  # real headers are a few hundred bytes


# --------------------------------------------------------------------------- reading


def read_ply(path: Path, max_points: int | None) -> PointCloud:
    """The vertices (and normals, if any) of a PLY file; later elements such as faces are never read."""
    header, data_start = _ply_header(path)
    vertex = _vertex_element(path.name, header)
    if max_points is not None and vertex.count > max_points:
        raise ScanError(f"{path.name}: {vertex.count} points is more than the maximum of {max_points}")
    wanted = header.elements[: header.elements.index(vertex) + 1]
    _check_declared_sizes(path, header, wanted, data_start)
    try:
        _read_ply_elements(path, header, wanted, data_start)
    except plyfile.PlyParseError as exc:
        raise ScanError(f"{path.name}: not a readable PLY file ({_ply_reason(exc)})") from None
    except (ValueError, EOFError, UnicodeDecodeError, IndexError, TypeError, OverflowError, MemoryError) as exc:
        raise ScanError(f"{path.name}: not a readable PLY file ({exc})") from None
    try:
        points = _columns(vertex, ("x", "y", "z"))
    except (ValueError, TypeError) as exc:  # a list-typed x, say
        raise ScanError(f"{path.name}: vertex coordinates are not numbers ({exc})") from None
    points = points.reshape(-1, 3)
    check_finite(path.name, points, lambda i: f"vertex {i}")
    return PointCloud(points=points, normals=_ply_normals(vertex), attributes=_ply_attributes(vertex))


def _columns(vertex: plyfile.PlyElement, names: tuple[str, str, str]) -> np.ndarray:
    """Three vertex properties as (N, 3) doubles.

    A float property's bytes can be a signalling NaN (random or corrupt
    data), whose cast to double raises numpy's "invalid value" RuntimeWarning;
    the NaN itself is what the checks after this refuse, by name and vertex,
    so the cast's note would only be noise in the API's and worker's logs.
    """
    with np.errstate(invalid="ignore"):
        return np.column_stack([np.asarray(vertex[c], dtype=np.float64) for c in names])


def _ply_header(path: Path) -> tuple[plyfile.PlyData, int]:
    """The parsed header (elements with counts, no data) and the offset its data starts at.

    The header must end within ``_HEADER_LIMIT`` bytes: plyfile reads it a
    character at a time, so a "header" that is a 500 MB line would hold the
    API for minutes before failing.
    """
    with open(path, "rb") as stream:
        head = stream.read(_HEADER_LIMIT)
    if not head.startswith(b"ply"):
        raise ScanError(f"{path.name}: not a readable PLY file (it does not start with 'ply')")
    if b"end_header" not in head:
        raise ScanError(
            f"{path.name}: not a readable PLY file (no end_header in its first {_HEADER_LIMIT // 1024} KiB)"
        )
    buffer = io.BytesIO(head)
    try:
        header = plyfile.PlyData._parse_header(buffer)
    except plyfile.PlyParseError as exc:
        raise ScanError(f"{path.name}: not a readable PLY file ({_ply_reason(exc)})") from None
    except (ValueError, TypeError, UnicodeDecodeError, IndexError, MemoryError) as exc:
        raise ScanError(f"{path.name}: not a readable PLY file (bad header: {exc})") from None
    return header, buffer.tell()


def _check_declared_sizes(
    path: Path, header: plyfile.PlyData, elements: list[plyfile.PlyElement], data_start: int
) -> None:
    """Refuse row counts the file is too short to hold, before anything is allocated for them.

    plyfile allocates an array of the declared count up front, so a ten-line
    file whose header declares 10^12 vertices would ask numpy for terabytes.
    Every row takes at least a known number of bytes (binary: its fixed-size
    fields; text: a character and a separator per property), which bounds
    the count by the bytes that actually follow the header.
    """
    available = path.stat().st_size - data_start
    needed = 0
    for element in elements:
        if element.count < 0:
            raise ScanError(f"{path.name}: not a readable PLY file (element {element.name!r} has a negative count)")
        needed += element.count * _min_row_bytes(element, header.text)
        if needed > available:
            raise ScanError(
                f"{path.name}: the file is truncated or its header is wrong: it declares "
                f"{element.count} {element.name!r} rows, more than the {available} bytes after the header can hold"
            )


def _min_row_bytes(element: plyfile.PlyElement, text: bool) -> int:
    if text:
        return max(1, 2 * len(element.properties))
    size = 0
    for prop in element.properties:
        dtype = prop.len_dtype if isinstance(prop, plyfile.PlyListProperty) else prop.val_dtype
        size += np.dtype(dtype).itemsize
    return max(1, size)


def _read_ply_elements(
    path: Path, header: plyfile.PlyData, elements: list[plyfile.PlyElement], data_start: int
) -> None:
    """Fill ``elements`` (a prefix of the file's) with their data; later ones are never read.

    A mesh's faces come after its vertices, and plyfile reads variable-length
    lists row by row in Python (about 5 us a face): a scan only needs the
    vertices, so skipping the rest keeps a 40M-face upload from costing minutes.
    """
    with open(path, "rb") as stream:
        stream.seek(data_start)
        data_stream = io.TextIOWrapper(stream, "ascii") if header.text else stream
        for element in elements:
            element._read(data_stream, header.text, header.byte_order, "c")


def _ply_reason(exc: plyfile.PlyParseError) -> str:
    text = str(exc)
    if "early end-of-file" in text:
        return f"the file is truncated: {text}"
    return text


def _vertex_element(name: str, data: plyfile.PlyData) -> plyfile.PlyElement:
    names = [e.name for e in data.elements]
    candidates = [e for e in data.elements if e.name == "vertex"]
    candidates += [e for e in data.elements if e.name != "vertex"]
    for element in candidates:
        props = {p.name for p in element.properties}
        if {"x", "y", "z"} <= props:
            return element
    if "vertex" in names:
        raise ScanError(f"{name}: the PLY 'vertex' element has no x, y and z properties")
    raise ScanError(f"{name}: the PLY file has no vertex element (elements: {', '.join(names) or 'none'})")


def _ply_attributes(vertex: plyfile.PlyElement) -> dict[str, np.ndarray]:
    """Every scalar vertex property but position and normal (colour, intensity, ...), as read."""
    taken = _RESERVED_NAMES | {name for names in _NORMAL_NAMES for name in names}
    return {
        prop.name: np.asarray(vertex[prop.name])
        for prop in vertex.properties
        if prop.name not in taken and not isinstance(prop, plyfile.PlyListProperty) and prop.name.isidentifier()
    }


def _ply_normals(vertex: plyfile.PlyElement) -> np.ndarray | None:
    props = {p.name for p in vertex.properties}
    for names in _NORMAL_NAMES:
        if set(names) <= props:
            try:
                normals = _columns(vertex, names)
            except (ValueError, TypeError):
                return None
            return normals if np.isfinite(normals).all() else None
    return None


# --------------------------------------------------------------------------- writing


def write_ply(
    path: Path, points: np.ndarray, normals: np.ndarray | None, extra: dict[str, np.ndarray], ascii: bool
) -> None:
    """Write checked arrays atomically: binary little endian unless ``ascii``, coordinates as doubles."""
    ply = _ply_data(path.name, points, normals, extra, ascii)
    atomic_write(path, lambda handle: ply.write(handle))


def _ply_data(
    name: str, points: np.ndarray, normals: np.ndarray | None, extra: dict[str, np.ndarray], ascii: bool
) -> plyfile.PlyData:
    fields: list[tuple[str, np.ndarray, str]] = [(c, points[:, i], "f8") for i, c in enumerate("xyz")]
    if normals is not None:
        fields += [(c, normals[:, i], "f4") for i, c in enumerate(("nx", "ny", "nz"))]
    for key, values in extra.items():
        fields.append((key, *_extra_column(name, key, values, points.shape[0])))
    vertex = np.empty(points.shape[0], dtype=[(key, dtype) for key, _, dtype in fields])
    for key, values, _ in fields:
        vertex[key] = values
    element = plyfile.PlyElement.describe(vertex, "vertex")
    return plyfile.PlyData([element], text=ascii, byte_order="<")


def _extra_column(name: str, key: str, values: np.ndarray, n: int) -> tuple[np.ndarray, str]:
    """A PLY-typed column: bool -> uchar, wide ints narrowed when they fit."""
    if not key.isidentifier() or key in _RESERVED_NAMES:
        raise ScanError(f"cannot write {name}: {key!r} is not a usable vertex property name")
    array = np.asarray(values)
    if array.shape != (n,):
        raise ScanError(f"cannot write {name}: property {key!r} has shape {array.shape}, expected ({n},)")
    if array.dtype == np.bool_:
        return array.astype(np.uint8), "u1"
    if array.dtype.kind == "f":
        return array, "f8" if array.dtype.itemsize > 4 else "f4"
    if array.dtype.kind in "iu":
        for dtype in ("u1", "i1", "u2", "i2", "u4", "i4"):
            info = np.iinfo(dtype)
            if array.size == 0 or (array.min() >= info.min and array.max() <= info.max):
                return array.astype(dtype), dtype
        raise ScanError(f"cannot write {name}: property {key!r} does not fit a 32-bit PLY integer")
    raise ScanError(f"cannot write {name}: property {key!r} has unsupported type {array.dtype}")
