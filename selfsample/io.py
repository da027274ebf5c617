"""Read and write point scans (PLY and XYZ text) with errors a person can act on.

Every problem with an input file -- missing, empty, unknown format, ragged or
non-numeric rows, NaN/inf coordinates, too few or too many points, all
points identical, a truncated binary PLY -- raises :class:`ScanError`, whose
message names the file and the problem. Callers (CLI, worker, API) show that
message as it is, so it must never be a traceback or a parser's jargon.

PLY goes through ``plyfile`` (it reads binary PLY of 1M points in ~10 ms and
exposes every vertex property, which trimesh hides in raw metadata). XYZ text
is read with numpy because trimesh's XYZ reader takes a 6-column file's
normals for colours and refuses ``.txt``/``.pts``.

Writes are atomic: the data goes to a temporary file in the target directory
which is renamed over the target only once complete, so a crash or an error
never leaves a half-written scan (or a stray temporary file) behind.
"""

from __future__ import annotations

import io
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import plyfile

MIN_POINTS = 100
"""Fewer points than this cannot give kNN normals, labels and two disjoint subsets."""

MAX_COORDINATE = 1e30
"""Larger coordinates overflow the engine's float arithmetic (squares pass 1e308); no unit needs them."""

XYZ_SUFFIXES = (".xyz", ".txt", ".pts", ".csv")
PLY_SUFFIXES = (".ply",)
FORMATS = ("ply", "xyz")

_XYZ_COMMENTS = ("#", "//")
_XYZ_MAX_COLUMNS = 256  # x y z, normals, colours, intensity, time...: never hundreds
_XYZ_FLOAT_FORMAT = "%.12g"  # enough digits for survey coordinates (1e5 m at 1e-6 m)
_NORMAL_COLUMNS_TOLERANCE = 0.05  # |n| within 1 +- this counts as a unit vector
_NORMAL_COLUMNS_SHARE = 0.9  # share of rows that must look like unit vectors
_PLY_NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
_RESERVED_NAMES = {"x", "y", "z", "nx", "ny", "nz"}
_PLY_HEADER_LIMIT = 64 * 1024  # real headers are a few hundred bytes


class ScanError(ValueError):
    """An input or output scan is unusable; the message says why, for a person."""


@dataclass
class PointCloud:
    """A scan's points, in the file's own coordinates and units.

    ``normals`` are kept when the file carried them (PLY ``nx ny nz``, or XYZ
    columns 4-6 that are unit vectors); the labelling re-estimates its own.
    """

    points: np.ndarray  # (N, 3) float64
    normals: np.ndarray | None = None  # (N, 3) float64

    def __len__(self) -> int:
        return int(self.points.shape[0])


# --------------------------------------------------------------------------- reading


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
    reader = _read_ply if kind == "ply" else _read_xyz
    try:
        cloud = reader(path, max_points)
    except OSError as exc:  # permission denied, I/O error: not the user's data at fault, still clear
        raise ScanError(f"{path.name}: cannot read the file ({exc.strerror or exc})") from None
    _check_points(path.name, cloud.points, min_points, max_points)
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


def _check_points(name: str, points: np.ndarray, min_points: int, max_points: int | None) -> None:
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


def _check_finite(name: str, points: np.ndarray, where: Callable[[int], str]) -> None:
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        count = int((~finite).sum())
        raise ScanError(
            f"{name}: {count} point(s) have NaN or infinite coordinates (first at {where(bad)})"
        )


# PLY -----------------------------------------------------------------------


def _read_ply(path: Path, max_points: int | None) -> PointCloud:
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
        points = np.column_stack([np.asarray(vertex[c], dtype=np.float64) for c in "xyz"])
    except (ValueError, TypeError) as exc:  # a list-typed x, say
        raise ScanError(f"{path.name}: vertex coordinates are not numbers ({exc})") from None
    points = points.reshape(-1, 3)
    _check_finite(path.name, points, lambda i: f"vertex {i}")
    return PointCloud(points=points, normals=_ply_normals(vertex))


def _ply_header(path: Path) -> tuple[plyfile.PlyData, int]:
    """The parsed header (elements with counts, no data) and the offset its data starts at.

    The header must end within ``_PLY_HEADER_LIMIT`` bytes: plyfile reads it a
    character at a time, so a "header" that is a 500 MB line would hold the
    API for minutes before failing.
    """
    with open(path, "rb") as stream:
        head = stream.read(_PLY_HEADER_LIMIT)
    if not head.startswith(b"ply"):
        raise ScanError(f"{path.name}: not a readable PLY file (it does not start with 'ply')")
    if b"end_header" not in head:
        raise ScanError(
            f"{path.name}: not a readable PLY file (no end_header in its first {_PLY_HEADER_LIMIT // 1024} KiB)"
        )
    stream = io.BytesIO(head)
    try:
        header = plyfile.PlyData._parse_header(stream)
    except plyfile.PlyParseError as exc:
        raise ScanError(f"{path.name}: not a readable PLY file ({_ply_reason(exc)})") from None
    except (ValueError, TypeError, UnicodeDecodeError, IndexError, MemoryError) as exc:
        raise ScanError(f"{path.name}: not a readable PLY file (bad header: {exc})") from None
    return header, stream.tell()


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


def _ply_normals(vertex: plyfile.PlyElement) -> np.ndarray | None:
    props = {p.name for p in vertex.properties}
    for names in _PLY_NORMAL_NAMES:
        if set(names) <= props:
            try:
                normals = np.column_stack([np.asarray(vertex[c], dtype=np.float64) for c in names])
            except (ValueError, TypeError):
                return None
            return normals if np.isfinite(normals).all() else None
    return None


# XYZ -----------------------------------------------------------------------


def _read_xyz(path: Path, max_points: int | None) -> PointCloud:
    header_line, first_data, delimiter, columns = _xyz_layout(path)
    if first_data is None:
        raise ScanError(f"{path.name}: the file contains no points (only comments or a header)")
    if columns > _XYZ_MAX_COLUMNS:
        raise ScanError(
            f"{path.name}: line {first_data + 1} has {columns} values; an XYZ row holds x y z "
            f"and at most {_XYZ_MAX_COLUMNS - 3} more columns"
        )
    try:
        table = np.loadtxt(
            path,
            dtype=np.float64,
            comments=list(_XYZ_COMMENTS),
            delimiter=delimiter,
            skiprows=header_line + 1 if header_line is not None else 0,
            max_rows=_xyz_max_rows(path, columns, max_points),
            ndmin=2,
            encoding="utf-8",
        )
    except (ValueError, UnicodeDecodeError):
        raise ScanError(_diagnose_xyz(path, header_line, delimiter)) from None
    if max_points is not None and table.shape[0] > max_points:
        raise ScanError(f"{path.name}: more than the maximum of {max_points} points")
    if table.shape[1] < 3:
        raise ScanError(
            f"{path.name}: each row needs at least 3 numbers (x y z), found {table.shape[1]}"
        )
    points = np.ascontiguousarray(table[:, :3])
    _check_finite(path.name, points, lambda i: f"line {_xyz_line_of_row(path, header_line, delimiter, i)}")
    return PointCloud(points=points, normals=_xyz_normals(table))


def _xyz_max_rows(path: Path, columns: int, max_points: int | None) -> int:
    """The most rows the file can hold, capped at one past ``max_points``.

    numpy's loadtxt allocates ``max_rows`` x (columns of the first row) up
    front: a 70 KB file whose first row has 30 000 values, read with
    ``max_rows`` = 10 million, asks for 2 TB. Each value takes at least two
    bytes (a digit and a separator), which bounds the rows by the file size.
    """
    possible = path.stat().st_size // (2 * max(columns, 1)) + 1
    return possible if max_points is None else min(possible, max_points + 1)


def _xyz_normals(table: np.ndarray) -> np.ndarray | None:
    """Columns 4-6 are normals only if they are unit vectors (not colours, not intensity)."""
    if table.shape[1] < 6:
        return None
    normals = np.ascontiguousarray(table[:, 3:6])
    if not np.isfinite(normals).all():
        return None
    length = np.linalg.norm(normals, axis=1)
    unit = np.abs(length - 1.0) <= _NORMAL_COLUMNS_TOLERANCE
    return normals if unit.mean() >= _NORMAL_COLUMNS_SHARE else None


def _xyz_rows(path: Path) -> Iterator[tuple[int, str]]:
    """(0-based line number, text without comments, stripped) of every non-blank line."""
    try:
        with open(path, encoding="utf-8") as handle:
            for number, line in enumerate(handle):
                for marker in _XYZ_COMMENTS:
                    cut = line.find(marker)
                    if cut >= 0:
                        line = line[:cut]
                line = line.strip()
                if line:
                    yield number, line
    except UnicodeDecodeError:
        raise ScanError(f"{path.name}: not a text file (it is not UTF-8; binary data?)") from None


def _split(line: str, delimiter: str | None) -> list[str]:
    return [t.strip() for t in line.split(delimiter)] if delimiter else line.split()


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _xyz_layout(path: Path) -> tuple[int | None, int | None, str | None, int]:
    """(header line, first data line, delimiter, its number of values): a first
    non-numeric line is a header."""
    with open(path, "rb") as handle:
        if b"\0" in handle.read(4096):
            raise ScanError(f"{path.name}: not a text file (it contains binary data)")
    header: int | None = None
    for number, line in _xyz_rows(path):
        delimiter = _delimiter(line)
        tokens = _split(line, delimiter)
        if all(_is_number(t) for t in tokens):
            return header, number, delimiter, len(tokens)
        if header is not None:
            raise ScanError(f"{path.name}: line {number + 1} is not numeric: {line[:60]!r}")
        header = number
    return header, None, None, 0


def _delimiter(line: str) -> str | None:
    if "," in line:
        return ","
    if ";" in line:
        return ";"
    return None  # any whitespace: spaces and tabs


def _diagnose_xyz(path: Path, header_line: int | None, delimiter: str | None) -> str:
    """Name the first bad line; only runs after numpy has refused the file."""
    columns: int | None = None
    for number, line in _xyz_rows(path):
        if number == header_line:
            continue
        tokens = _split(line, delimiter)
        bad = [t for t in tokens if not _is_number(t)]
        if bad:
            return f"{path.name}: line {number + 1} is not numeric ({bad[0][:30]!r} is not a number)"
        if columns is None:
            columns = len(tokens)
        elif len(tokens) != columns:
            return (
                f"{path.name}: line {number + 1} has {len(tokens)} values but earlier rows have "
                f"{columns} (ragged rows)"
            )
    return f"{path.name}: not a readable XYZ file"


def _xyz_line_of_row(path: Path, header_line: int | None, delimiter: str | None, row: int) -> int:
    seen = 0
    for number, _ in _xyz_rows(path):
        if number == header_line:
            continue
        if seen == row:
            return number + 1
        seen += 1
    return row + 1


# --------------------------------------------------------------------------- writing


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
    points = _as_xyz_array("points", points)
    if normals is not None:
        normals = _as_xyz_array("normals", normals)
        if normals.shape[0] != points.shape[0]:
            raise ScanError(f"cannot write {path.name}: {normals.shape[0]} normals for {points.shape[0]} points")
    if kind == "xyz" and extra:
        raise ScanError(f"cannot write {path.name}: XYZ text holds no extra properties; write a .ply")
    if kind == "ply":
        ply = _ply_data(path.name, points, normals, extra or {}, ascii)
        _atomic_write(path, lambda handle: ply.write(handle))
    else:
        table = points if normals is None else np.hstack([points, normals])
        _atomic_write(path, lambda handle: np.savetxt(handle, table, fmt=_XYZ_FLOAT_FORMAT))
    return path


def _as_xyz_array(what: str, values: np.ndarray) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ScanError(f"cannot write {what} of shape {array.shape}: expected (N, 3)")
    if not np.isfinite(array).all():
        raise ScanError(f"cannot write {what}: {int((~np.isfinite(array)).any(axis=1).sum())} rows are NaN or infinite")
    return array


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


def _atomic_write(path: Path, write: Callable[[object], None]) -> None:
    """Write through a temp file in the same directory, then rename over ``path``."""
    directory = path.parent
    if not directory.is_dir():
        raise ScanError(f"cannot write {path}: the folder {directory} does not exist")
    try:
        fd, temp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise ScanError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        # mkstemp makes the file private (0600); give the result the target's
        # mode, or the usual 0644, as a plain open() would have.
        os.fchmod(fd, path.stat().st_mode & 0o777 if path.is_file() else 0o644)
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp_name, path)
    except BaseException as exc:
        try:
            os.unlink(temp_name)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise ScanError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
