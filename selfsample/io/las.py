"""LAS and LAZ (LiDAR) scans, through ``laspy`` and its ``lazrs`` backend for LAZ.

The scaled x y z of every point record are read, and as attributes its
intensity, class and colour and any extra-bytes field, each where the file
records it (a field that is zero throughout is left out: LAS stores zero
where the scanner recorded nothing); return numbers, scan angles and GPS
times are not. Extra-bytes fields named ``nx ny nz`` are the normals. laspy
believes the header's point count (it allocates the records up front), so
the count is bounded first: by the bytes after the header for LAS, by
``max_points`` and a generous compression ratio for LAZ.

Written is LAS 1.4, point format 7 with colour and 6 without: colour as the
format's 16-bit channels (8-bit colour scaled by 257, so white stays white),
intensity and class in their own fields, normals and every other attribute
as extra-bytes fields of their own type. Coordinates are integers in LAS, so
the writer picks a decimal scale that keeps about nine significant digits of
the cloud's extent.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import BinaryIO

import laspy
import numpy as np

from selfsample.io.atomic import atomic_write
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
            normals = _las_normals(attributes)
    except ScanError:
        raise
    except OSError:
        raise
    except Exception as exc:  # laspy, struct and the lazrs (Rust) decoder each raise their own kinds
        raise ScanError(f"{path.name}: not a readable LAS/LAZ file ({_reason(path, exc)})") from None
    except BaseException as exc:
        if type(exc).__name__ != "PanicException":  # a Rust panic in lazrs, which pyo3 makes a BaseException
            raise
        raise ScanError(f"{path.name}: not a readable LAZ file (the decoder failed: {_reason(path, exc)})") from None
    if points.shape[0] < count:
        raise ScanError(
            f"{path.name}: the file is truncated: its header declares {count} points, {points.shape[0]} could be read"
        )
    check_finite(path.name, points, lambda i: f"point {i}")
    return PointCloud(points=points, normals=normals, attributes=attributes)


_LAS_FIELDS = ("intensity", "classification", "red", "green", "blue")
_NORMAL_FIELDS = ("nx", "ny", "nz")
_COLOUR = ("red", "green", "blue")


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


def _las_normals(attributes: dict[str, np.ndarray]) -> np.ndarray | None:
    """Normals from ``nx ny nz`` extra-bytes fields (taken out of the attributes), where all three are there."""
    if not all(name in attributes for name in _NORMAL_FIELDS):
        return None
    normals = np.column_stack([attributes.pop(name).astype(np.float64) for name in _NORMAL_FIELDS])
    return normals if np.isfinite(normals).all() else None


def _check_record_counts(path: Path, head: bytes) -> None:
    """Refuse (E)VLR counts the file is too short to hold: laspy reads that many headers, past the end too."""
    size = path.stat().st_size
    head = head.ljust(375, b"\0")  # laspy reads a field cut short by the end as its bytes there, little-endian
    counts = [("VLRs", struct.unpack_from("<I", head, 100)[0], _VLR_HEADER_BYTES)]
    if head[25] >= 4:  # laspy reads EVLRs where the minor version is 4 or more
        first, count = struct.unpack_from("<QI", head, 235)
        if count and first + count * _EVLR_HEADER_BYTES > size:
            raise ScanError(
                f"{path.name}: the file is truncated or its header is wrong: it declares {count} extended VLRs "
                f"from byte {first} of {size}"
            )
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


def _reason(path: Path, exc: BaseException) -> str:
    text = str(exc).replace(str(path), path.name).strip() or type(exc).__name__
    return text[:200]


# --------------------------------------------------------------------------- writing


def write_las(
    path: Path, points: np.ndarray, normals: np.ndarray | None, extra: dict[str, np.ndarray], compress: bool
) -> None:
    """Write checked arrays atomically as LAS 1.4 (LAZ when ``compress``)."""
    las = _las_data(path.name, points, normals, extra)
    atomic_write(path, lambda handle: _write(las, handle, compress))


def _write(las: laspy.LasData, handle: BinaryIO, compress: bool) -> None:
    backend = laspy.LazBackend.Lazrs if compress else None
    las.write(handle, do_compress=compress, laz_backend=backend)


def _las_data(name: str, points: np.ndarray, normals: np.ndarray | None, extra: dict[str, np.ndarray]) -> laspy.LasData:
    colour = all(c in extra for c in _COLOUR)
    header = laspy.LasHeader(point_format=7 if colour else 6, version="1.4")
    header.offsets, header.scales = _quantisation(points)
    columns = dict(extra)
    if normals is not None:
        columns.update({c: normals[:, i].astype(np.float32) for i, c in enumerate(_NORMAL_FIELDS)})
    standard = {"intensity", "classification", *(_COLOUR if colour else ())}
    others = {key: _plain(v) for key, v in columns.items() if key not in standard}
    for key, values in others.items():
        header.add_extra_dim(laspy.ExtraBytesParams(name=key, type=_extra_type(name, key, values)))
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    if "intensity" in columns:
        las.intensity = _fit(columns["intensity"], np.uint16)
    if "classification" in columns:
        las.classification = _fit(columns["classification"], np.uint8)
    if colour:
        for c in _COLOUR:
            las[c] = _colour16(columns[c])
    for key, values in others.items():
        las[key] = values
    return las


def _quantisation(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets at the cloud's floor and a power-of-ten scale: int32 steps over ~nine digits of its extent."""
    low = np.floor(points.min(axis=0)) if len(points) else np.zeros(3)
    extent = float(np.max(points.max(axis=0) - low)) if len(points) else 1.0
    scale = 10.0 ** math.ceil(math.log10(max(extent, 1e-300) / 2e9))
    return low, np.full(3, scale)


def _extra_type(name: str, key: str, values: np.ndarray) -> np.dtype:
    """The numpy type of an extra-bytes field: LAS holds 1- to 8-byte ints and floats, one value a point."""
    if not key.isidentifier() or key in ("x", "y", "z"):
        raise ScanError(f"cannot write {name}: {key!r} is not a usable LAS field name")
    if values.dtype.kind in "iuf" and values.ndim == 1:
        return values.dtype
    raise ScanError(f"cannot write {name}: field {key!r} has unsupported type {values.dtype}")


def _plain(values: np.ndarray) -> np.ndarray:
    values = np.asarray(values)
    return values.astype(np.uint8) if values.dtype == np.bool_ else values


def _fit(values: np.ndarray, dtype: type[np.integer]) -> np.ndarray:
    info = np.iinfo(dtype)
    return np.clip(np.rint(np.asarray(values, np.float64)), info.min, info.max).astype(dtype)


def _colour16(values: np.ndarray) -> np.ndarray:
    """LAS colour channels are 16-bit: 8-bit colour is spread over them (255 -> 65535)."""
    values = np.asarray(values)
    if values.dtype == np.uint8:
        return values.astype(np.uint16) * np.uint16(257)
    return _fit(values, np.uint16)
