"""E57 scans (ASTM E57), through ``pye57`` (libE57Format): every scan, merged in the file's frame.

An E57 file holds any number of scans, each in its own frame with a pose
(a rotation quaternion w x y z and a translation) that places it in the
file's frame. All of them are read, each pose applied (``p' = R p + t``),
and the points concatenated; the cloud's ``scans`` says how many were
merged. Invalid points (``cartesianInvalidState`` set) are dropped; a scan
in spherical coordinates is converted first. Colour and intensity become the
cloud's ``red``, ``green``, ``blue`` and ``intensity`` where every scan has them.

Written is one scan with x y z, colour
(8-bit, as E57 viewers expect: 16-bit LAS colour is scaled down) and
intensity where the cloud has them; E57 has no standard field for normals
or other scalars, so those are not written. pye57 stores coordinates as
single floats, so they are written about the cloud's centre, which goes in
the scan's pose (a translation, kept in double): what a reader gets back is
within about 1e-7 of the cloud's extent of what was written.

The library believes each scan's declared point count (it allocates its
buffers up front), so the counts are bounded by ``max_points`` and by the
bytes in the file before anything is read.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pye57
from pye57 import libe57

from selfsample.io.cloud import PointCloud, ScanError, check_finite

E57_SUFFIXES = (".e57",)
E57_MAGIC = b"ASTM-E57"

_MAX_POINTS_PER_BYTE = 16  # bit-packed coordinates take at least a few bits a point


def read_e57(path: Path, max_points: int | None) -> PointCloud:
    """Every scan of an E57 file, each moved by its pose into the file's frame, as one cloud."""
    with open(path, "rb") as stream:
        head = stream.read(len(E57_MAGIC))
    if head != E57_MAGIC:
        raise ScanError(f"{path.name}: not a readable E57 file (it does not start with 'ASTM-E57')")
    try:
        e57 = pye57.E57.__new__(pye57.E57)  # not E57(): its error path names a Windows-only exception
        e57.path = str(path)
        e57.image_file = libe57.ImageFile(str(path), "r")
        try:
            parts, attributes = _read_scans(path, e57, max_points)
        finally:
            e57.close()
    except ScanError:
        raise
    except Exception as exc:  # libE57Format (C++) and pye57 raise E57Exception, ValueError, bare Exception
        raise ScanError(f"{path.name}: not a readable E57 file ({_reason(path, exc)})") from None
    if not parts:
        raise ScanError(f"{path.name}: the E57 file holds no scans")
    points = np.concatenate(parts) if len(parts) > 1 else parts[0]
    check_finite(path.name, points, lambda i: f"point {i} of the merged scans")
    return PointCloud(points=points, scans=len(parts), attributes=attributes)


_E57_FIELDS = {"colorRed": "red", "colorGreen": "green", "colorBlue": "blue", "intensity": "intensity"}
E57_ATTRIBUTES = frozenset(_E57_FIELDS.values())
"""The attributes an E57 file holds (as the standard's colour and intensity fields)."""


def _read_scans(path: Path, e57: Any, max_points: int | None) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
    """Each scan's points in the file's frame, and the colour and intensity every scan records."""
    count = int(e57.scan_count)
    headers = [e57.get_header(i) for i in range(count)]
    declared = sum(int(h.point_count) for h in headers)
    if max_points is not None and declared > max_points:
        raise ScanError(f"{path.name}: {declared} points in {count} scans is more than the maximum of {max_points}")
    size = path.stat().st_size
    if declared > _MAX_POINTS_PER_BYTE * size:
        raise ScanError(
            f"{path.name}: the file is truncated or its header is wrong: it declares {declared} points in {size} bytes"
        )
    parts, fields = [], []
    for index, header in enumerate(headers):
        data = e57.read_scan(index, intensity=True, colors=True, ignore_missing_fields=True, transform=False)
        local = np.column_stack([np.asarray(data[c], dtype=np.float64) for c in _cartesian(data)])
        parts.append(_to_file_frame(path, index, local, header))
        fields.append({name: np.asarray(data[key]) for key, name in _E57_FIELDS.items() if key in data})
    shared = set.intersection(*(set(f) for f in fields)) if fields else set()
    attributes = {
        name: np.concatenate([f[name] for f in fields])
        for name in _E57_FIELDS.values()
        if name in shared and all(len(f[name]) == len(p) for f, p in zip(fields, parts, strict=True))
    }
    return parts, attributes


def _cartesian(data: dict[str, np.ndarray]) -> tuple[str, str, str]:
    """The x y z fields, converting spherical (range, azimuth, elevation) ones in place."""
    if "cartesianX" in data:
        return "cartesianX", "cartesianY", "cartesianZ"
    r, az, el = (np.asarray(data[c], np.float64) for c in ("sphericalRange", "sphericalAzimuth", "sphericalElevation"))
    data["x"], data["y"], data["z"] = r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)
    return "x", "y", "z"


def _to_file_frame(path: Path, index: int, local: np.ndarray, header: Any) -> np.ndarray:
    """``R p + t`` for the scan's pose (none: the identity)."""
    if not header.has_pose():
        return local
    w, x, y, z = (float(v) for v in header.rotation)
    t = np.asarray(header.translation, dtype=np.float64).reshape(3)
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    if not np.isfinite(norm) or norm < 1e-12 or not np.isfinite(t).all():
        raise ScanError(f"{path.name}: scan {index} has an unusable pose (rotation {[w, x, y, z]}, translation {t})")
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return local @ rotation.T + t


def _reason(path: Path, exc: Exception) -> str:
    text = str(exc).split("****", 1)[0]  # libE57Format's message, before its debug dump
    text = text.replace(str(path), path.name).strip() or type(exc).__name__
    return " ".join(text.split())[:200]


# --------------------------------------------------------------------------- writing


def write_e57(path: Path, points: np.ndarray, extra: dict[str, np.ndarray]) -> None:
    """Write one scan atomically: libE57Format writes to a path, so through a temp file renamed when done."""
    centre = (points.min(axis=0) + points.max(axis=0)) / 2 if len(points) else np.zeros(3)
    local = points - centre
    data = {"cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2]}
    if all(c in extra for c in ("red", "green", "blue")):
        data.update({f"color{c.title()}": _colour8(extra[c]) for c in ("red", "green", "blue")})
    if "intensity" in extra:
        data["intensity"] = np.asarray(extra["intensity"], dtype=np.float32)
    data = {key: np.ascontiguousarray(values) for key, values in data.items()}
    if not path.parent.is_dir():
        raise ScanError(f"cannot write {path}: the folder {path.parent} does not exist")
    fd, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        writer = pye57.E57(temp, mode="w")
        try:
            writer.write_scan_raw(data, name=path.stem, rotation=np.array([1.0, 0, 0, 0]), translation=centre)
        finally:
            writer.close()
        with open(temp, "rb") as done:
            os.fsync(done.fileno())
        os.chmod(temp, 0o644)
        os.replace(temp, path)
    except BaseException as exc:
        Path(temp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise ScanError(f"cannot write {path}: {exc.strerror or exc}") from None
        if isinstance(exc, Exception) and not isinstance(exc, ScanError):
            raise ScanError(f"cannot write {path}: {_reason(Path(temp), exc)}") from None
        raise


def _colour8(values: np.ndarray) -> np.ndarray:
    """E57 colour as 8 bits: 16-bit channels (LAS) are scaled down, 8-bit ones kept."""
    values = np.asarray(values)
    if values.dtype != np.uint8 and values.size and values.max() > 255:
        values = np.rint(values.astype(np.float64) / 257.0)
    return np.clip(values, 0, 255).astype(np.uint8)
