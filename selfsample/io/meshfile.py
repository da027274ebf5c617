"""OBJ and OFF mesh files read as vertex clouds: the vertices only, faces (and all else) ignored.

OBJ: every ``v x y z [w | r g b]`` line is a vertex; ``vn``, ``vt``, ``f``,
groups and materials are skipped. OFF (and COFF, NOFF, ...): the ``OFF``
header, then ``vertices faces edges``, then one vertex a line; text only
(``OFF BINARY`` is refused by name). Both are parsed line by line in Python,
bounded by the file's size and ``max_points``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from selfsample.io.cloud import PointCloud, ScanError, check_finite
from selfsample.io.xyz import is_number

OBJ_SUFFIXES = (".obj",)
OFF_SUFFIXES = (".off",)

_OFF_KEYWORD = re.compile(r"^(ST)?C?N?4?n?OFF$")
_MIN_VERTEX_LINE = 6  # "0 0 0\n"


def is_off_header(line: str) -> bool:
    """Whether a first (non-comment) line is an OFF header: ``OFF``, ``COFF``, ``NOFF``, ``OFF 8 6 0``..."""
    tokens = line.split()
    return bool(tokens) and _OFF_KEYWORD.match(tokens[0]) is not None


def is_obj_vertex(line: str) -> bool:
    return line.startswith(("v ", "v\t"))


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    """(1-based line number, text without a # comment, stripped) of every non-blank line."""
    try:
        with open(path, encoding="utf-8") as handle:
            for number, line in enumerate(handle, start=1):
                if "\0" in line:
                    raise ScanError(f"{path.name}: not a text file (it contains binary data)")
                line = line.split("#", 1)[0].strip()
                if line:
                    yield number, line
    except UnicodeDecodeError:
        raise ScanError(f"{path.name}: not a text file (it is not UTF-8; binary data?)") from None


def _xyz(path: Path, number: int, tokens: list[str]) -> tuple[float, float, float]:
    if len(tokens) < 3:
        raise ScanError(f"{path.name}: line {number}: a vertex needs x y z, found {len(tokens)} value(s)")
    try:
        return float(tokens[0]), float(tokens[1]), float(tokens[2])
    except ValueError:
        bad = next(t for t in tokens[:3] if not is_number(t))
        raise ScanError(f"{path.name}: line {number} is not numeric ({bad[:30]!r} is not a number)") from None


def _as_cloud(path: Path, rows: list[tuple[float, float, float]], lines: list[int]) -> PointCloud:
    points = np.array(rows, dtype=np.float64).reshape(-1, 3)
    check_finite(path.name, points, lambda i: f"line {lines[i]}")
    return PointCloud(points=points)


def read_obj(path: Path, max_points: int | None) -> PointCloud:
    """The ``v`` lines of a Wavefront OBJ file."""
    rows: list[tuple[float, float, float]] = []
    lines: list[int] = []
    for number, line in _lines(path):
        if not is_obj_vertex(line):
            continue
        rows.append(_xyz(path, number, line.split()[1:]))
        lines.append(number)
        if max_points is not None and len(rows) > max_points:
            raise ScanError(f"{path.name}: more than the maximum of {max_points} points")
    if not rows:
        raise ScanError(f"{path.name}: the OBJ file has no vertex ('v x y z') lines")
    return _as_cloud(path, rows, lines)


def read_off(path: Path, max_points: int | None) -> PointCloud:
    """The vertices of an OFF file (the header's vertex count of them)."""
    with open(path, "rb") as stream:
        if b"BINARY" in stream.read(64).split(b"\n", 1)[0]:
            raise ScanError(f"{path.name}: binary OFF is not supported; save it as text OFF, PLY or OBJ")
    lines = _lines(path)
    first = next(lines, None)
    if first is None or not is_off_header(first[1]):
        raise ScanError(f"{path.name}: not a readable OFF file (it does not start with an 'OFF' header)")
    tokens = first[1].split()[1:]
    number = first[0]
    if not tokens:
        counts = next(lines, None)
        if counts is None:
            raise ScanError(f"{path.name}: not a readable OFF file (no vertex count after the header)")
        number, text = counts
        tokens = text.split()
    try:
        count = int(tokens[0])
    except (ValueError, IndexError):
        raise ScanError(f"{path.name}: line {number}: expected 'vertices faces edges' counts") from None
    if count < 0:
        raise ScanError(f"{path.name}: line {number}: a negative vertex count ({count})")
    if max_points is not None and count > max_points:
        raise ScanError(f"{path.name}: {count} points is more than the maximum of {max_points}")
    if count * _MIN_VERTEX_LINE > path.stat().st_size:
        raise ScanError(f"{path.name}: the file is truncated or its header is wrong: it declares {count} vertices")
    rows: list[tuple[float, float, float]] = []
    numbers: list[int] = []
    for number, line in lines:
        if len(rows) == count:
            break
        rows.append(_xyz(path, number, line.split()))
        numbers.append(number)
    if len(rows) < count:
        raise ScanError(f"{path.name}: the file is truncated: it declares {count} vertices, found {len(rows)}")
    return _as_cloud(path, rows, numbers)
