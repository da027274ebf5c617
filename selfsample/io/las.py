"""LAS and LAZ (LiDAR) scans, through ``laspy`` and its ``lazrs`` backend for LAZ.

The scaled x y z of every point record are read, and as attributes its
intensity, class and colour and any extra-bytes field, each where the file
records it (a field that is zero throughout is left out: LAS stores zero
where the scanner recorded nothing); return numbers, scan angles and GPS
times are not. laspy believes the header's point count (it
allocates the records up front), so the count is bounded first: by the bytes
after the header for LAS, by ``max_points`` and a generous compression ratio
for LAZ.
"""

from __future__ import annotations

import struct
from pathlib import Path

import laspy
import numpy as np

from selfsample.io.cloud import PointCloud, ScanError, check_finite

LAS_SUFFIXES = (".las",)
LAZ_SUFFIXES = (".laz",)
LAS_MAGIC = b"LASF"

_VLR_HEADER_BYTES = 54
_EVLR_HEADER_BYTES = 60
_LAZ_MAX_RATIO = 256  # points per compressed byte no real LAZ reaches (real ones: well under 1)


def is_compressed(head: bytes) -> bool:
    """Whether a LAS header's first bytes say its points are LAZ-compressed (bit 7 or 6 of the format id)."""
    return len(head) > 104 and bool(head[104] & 0xC0)


def read_las(path: Path, max_points: int | None) -> PointCloud:
    """The x y z of a LAS or LAZ file, in its own (scaled) coordinates."""
    with open(path, "rb") as stream:
        head = stream.read(375)
    if not head.startswith(LAS_MAGIC):
        raise ScanError(f"{path.name}: not a readable LAS/LAZ file (it does not start with 'LASF')")
    _check_record_counts(path, head)
    try:
        with laspy.open(path) as reader:
            header = reader.header
            count = int(header.point_count)
            _check_count(path, header, count, max_points)
            records = reader.read_points(count)
            points = np.column_stack(
                [
                    np.asarray(records.x, np.float64),
                    np.asarray(records.y, np.float64),
                    np.asarray(records.z, np.float64),
                ]
            )
            attributes = _las_attributes(records)
    except ScanError:
        raise
    except OSError:
        raise
    except Exception as exc:  # laspy, struct and the lazrs (Rust) decoder each raise their own kinds
        raise ScanError(f"{path.name}: not a readable LAS/LAZ file ({_reason(path, exc)})") from None
    if points.shape[0] < count:
        raise ScanError(
            f"{path.name}: the file is truncated: its header declares {count} points, {points.shape[0]} could be read"
        )
    check_finite(path.name, points, lambda i: f"point {i}")
    return PointCloud(points=points, attributes=attributes)


_LAS_FIELDS = ("intensity", "classification", "red", "green", "blue")


def _las_attributes(records: laspy.ScaleAwarePointRecord) -> dict[str, np.ndarray]:
    """The standard fields worth carrying and every extra-bytes scalar, skipping all-zero ones."""
    dimensions = set(records.point_format.dimension_names)
    extra = [name for name in records.point_format.extra_dimension_names if name.isidentifier()]
    attributes = {}
    for name in [n for n in _LAS_FIELDS if n in dimensions] + extra:
        values = np.asarray(records[name])
        if values.ndim == 1 and values.size and values.any():
            attributes[name] = values.copy()
    return attributes


def _check_record_counts(path: Path, head: bytes) -> None:
    """Refuse (E)VLR counts the file is too short to hold: laspy reads that many headers, past the end too."""
    size = path.stat().st_size
    counts = []
    if len(head) >= 104:
        counts.append(("VLRs", struct.unpack_from("<I", head, 100)[0], _VLR_HEADER_BYTES))
    if len(head) >= 247 and head[24] == 1 and head[25] >= 4:
        counts.append(("extended VLRs", struct.unpack_from("<I", head, 243)[0], _EVLR_HEADER_BYTES))
    for what, count, each in counts:
        if count * each > size:
            raise ScanError(
                f"{path.name}: the file is truncated or its header is wrong: it declares {count} {what} in {size} bytes"
            )


def _check_count(path: Path, header: laspy.LasHeader, count: int, max_points: int | None) -> None:
    if count < 0:
        raise ScanError(f"{path.name}: not a readable LAS/LAZ file (a negative point count)")
    if max_points is not None and count > max_points:
        raise ScanError(f"{path.name}: {count} points is more than the maximum of {max_points}")
    size = path.stat().st_size
    available = size - int(header.offset_to_point_data)
    if header.are_points_compressed:
        _check_chunk_table(path, header, count, size)
        if count > _LAZ_MAX_RATIO * max(size, 1):
            raise ScanError(
                f"{path.name}: the file is truncated or its header is wrong: it declares {count} points "
                f"in {size} compressed bytes"
            )
        return
    record = int(header.point_format.size)
    if available < 0 or count * record > available:
        raise ScanError(
            f"{path.name}: the file is truncated or its header is wrong: it declares {count} points "
            f"of {record} bytes, more than the {max(available, 0)} bytes after the header hold"
        )


def _check_chunk_table(path: Path, header: laspy.LasHeader, count: int, size: int) -> None:
    """Refuse a LAZ chunk table that claims more chunks than the points can fill.

    lazrs allocates the table (16 bytes a chunk) from its declared count, and
    a failed allocation in Rust aborts the whole process, API included.
    """
    start = int(header.offset_to_point_data)
    with open(path, "rb") as stream:
        stream.seek(start)
        pointer = stream.read(8)
        if len(pointer) < 8:
            raise ScanError(f"{path.name}: the file is truncated: no LAZ chunk table offset")
        table = struct.unpack("<q", pointer)[0]
        if table == -1:
            return  # no table: lazrs finds the chunks itself
        if not start + 8 <= table <= size - 8:
            raise ScanError(f"{path.name}: the file is truncated or its LAZ chunk table offset ({table}) is wrong")
        stream.seek(table)
        _, chunks = struct.unpack("<II", stream.read(8))
    if chunks > count + 1 or chunks * 2 > size:
        raise ScanError(
            f"{path.name}: the file is truncated or its LAZ chunk table is wrong: {chunks} chunks for {count} points"
        )


def _reason(path: Path, exc: Exception) -> str:
    text = str(exc).replace(str(path), path.name).strip() or type(exc).__name__
    return text[:200]
