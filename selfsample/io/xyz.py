"""XYZ text scans (``.xyz``, ``.txt``, ``.pts``, ``.csv``), through numpy.

Not through trimesh: its XYZ reader takes a 6-column file's normals for
colours and refuses ``.txt``/``.pts``. The reader accepts what scanners and
spreadsheets write -- comments, one header line, spaces, tabs, commas or
semicolons -- and, when numpy refuses a file, names the first bad line.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from selfsample.io.atomic import atomic_write
from selfsample.io.cloud import PointCloud, ScanError, check_finite

XYZ_SUFFIXES = (".xyz", ".txt", ".pts", ".csv")

_COMMENTS = ("#", "//")
_MAX_COLUMNS = 256  # x y z, normals, colours, intensity, time...: never hundreds
_FLOAT_FORMAT = "%.12g"  # enough digits for survey coordinates (1e5 m at 1e-6 m)
_NORMAL_COLUMNS_TOLERANCE = 0.05  # |n| within 1 +- this counts as a unit vector
_NORMAL_COLUMNS_SHARE = 0.9  # share of rows that must look like unit vectors
_NUMPY_EMPTY_LINE_NOTE = r"Input line \d+ contained no data and will not be counted towards `max_rows"


# --------------------------------------------------------------------------- reading


def read_xyz(path: Path, max_points: int | None) -> PointCloud:
    """x y z (and unit-vector normals in columns 4-6) of a text scan; other columns are ignored."""
    header_line, first_data, delimiter, columns = _xyz_layout(path)
    if first_data is None:
        raise ScanError(f"{path.name}: the file contains no points (only comments or a header)")
    if columns > _MAX_COLUMNS:
        raise ScanError(
            f"{path.name}: line {first_data + 1} has {columns} values; an XYZ row holds x y z "
            f"and at most {_MAX_COLUMNS - 3} more columns"
        )
    try:
        table = _load_table(path, delimiter, header_line, _xyz_max_rows(path, columns, max_points))
    except (ValueError, UnicodeDecodeError):
        raise ScanError(_diagnose_xyz(path, header_line, delimiter)) from None
    if max_points is not None and table.shape[0] > max_points:
        raise ScanError(f"{path.name}: more than the maximum of {max_points} points")
    if table.shape[1] < 3:
        raise ScanError(f"{path.name}: each row needs at least 3 numbers (x y z), found {table.shape[1]}")
    points = np.ascontiguousarray(table[:, :3])
    check_finite(path.name, points, lambda i: f"line {_xyz_line_of_row(path, header_line, delimiter, i)}")
    return PointCloud(points=points, normals=_xyz_normals(table))


def _load_table(path: Path, delimiter: str | None, header_line: int | None, max_rows: int) -> np.ndarray:
    """The rows after the header as one (rows, columns) array, comments and blank lines skipped.

    Given ``max_rows``, numpy notes every blank or comment-only line it meets
    (a UserWarning that since numpy 1.23 such lines no longer count towards
    ``max_rows``). Here they should not count, the bound holds either way, and
    the note would fill the worker's and the API's logs on every commented
    scan, so exactly that note is silenced. (``catch_warnings`` is not
    thread-safe before Python 3.14: two uploads read at once in the API's
    threads can leave this one filter in place, which silences only the note.)
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_NUMPY_EMPTY_LINE_NOTE, category=UserWarning)
        return np.loadtxt(
            path,
            dtype=np.float64,
            comments=list(_COMMENTS),
            delimiter=delimiter,
            skiprows=header_line + 1 if header_line is not None else 0,
            max_rows=max_rows,
            ndmin=2,
            encoding="utf-8",
        )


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
                for marker in _COMMENTS:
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


def is_number(token: str) -> bool:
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
        if all(is_number(t) for t in tokens):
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
        bad = [t for t in tokens if not is_number(t)]
        if bad:
            return f"{path.name}: line {number + 1} is not numeric ({bad[0][:30]!r} is not a number)"
        if columns is None:
            columns = len(tokens)
        elif len(tokens) != columns:
            return (
                f"{path.name}: line {number + 1} has {len(tokens)} values but earlier rows have {columns} (ragged rows)"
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


def write_xyz(path: Path, points: np.ndarray, normals: np.ndarray | None) -> None:
    """Write checked arrays atomically: x y z, and nx ny nz when normals are given, per line."""
    table = points if normals is None else np.hstack([points, normals])
    atomic_write(path, lambda handle: np.savetxt(handle, table, fmt=_FLOAT_FORMAT))
