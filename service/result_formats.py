"""The consolidated cloud in every output format: two stored by the worker, the rest made on first request.

The worker stores the result as binary PLY (every attribute, oriented
normals) and as XYZ text. The other formats are converted from that PLY the
first time a client asks, in the API, and kept in the job's folder, so a
second download (or a resumed one) gets the same bytes:

    formats/<sha256>.<ext>            the converted file, named by its content
    formats/result-<format>.sha256    which of those is the format's

Naming the file by its content means two converters racing (two API
processes) can never pair one file's bytes with another's checksum: each
writes its own file, the pointer names one of them, and the ETag a client
resumes against is always that file's. The cache follows the job's DELETE
(:mod:`service.job_cache`).
"""

from __future__ import annotations

import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from fastapi import HTTPException

from selfsample.io import ScanError, attributes_for, read_scan, write_scan
from service.job_cache import write_cache
from worker.keys import RESULT_PLY, STORED_RESULTS, ResultFormat, job_key
from worker.records import JobRecord
from worker.storage import Storage, file_sha256

__all__ = ["MADE", "ResultFormat", "extension", "result_file"]


@dataclass(frozen=True)
class Kind:
    ext: str  # selfsample.io's output format, and the file's extension
    ascii: bool = False


MADE: dict[str, Kind] = {
    "ply-ascii": Kind("ply", ascii=True),
    "las": Kind("las"),
    "laz": Kind("laz"),
    "e57": Kind("e57"),
}


def extension(fmt: str) -> str:
    return MADE[fmt].ext if fmt in MADE else fmt


_locks: dict[tuple[str, str], tuple[threading.Lock, int]] = {}  # a lock and how many hold or await it
_locks_guard = threading.Lock()


@contextmanager
def _one_at_a_time(job_id: str, fmt: str) -> Iterator[None]:
    """One conversion of a job's format at a time in this process; the others wait and
    then find it made. The lock goes once nobody holds or awaits it."""
    key = (job_id, fmt)
    with _locks_guard:
        lock, users = _locks.get(key, (threading.Lock(), 0))
        _locks[key] = (lock, users + 1)
    try:
        with lock:
            yield
    finally:
        with _locks_guard:
            lock, users = _locks[key]
            if users == 1:
                del _locks[key]
            else:
                _locks[key] = (lock, users - 1)


def result_file(
    storage: Storage, record: JobRecord, fmt: str, job_exists: Callable[[], bool]
) -> tuple[str, str | None]:
    """The storage key of the job's result in ``fmt`` and its SHA-256 (None for a file
    stored before checksums were kept). Converts on the first request; raises
    HTTPException 410 when the stored PLY is gone, 503 when there is no room to keep
    the conversion."""
    files = (record.result or {}).get("files", {})
    if fmt in STORED_RESULTS:
        name = STORED_RESULTS[fmt]
        return job_key(record.id, name), (files.get(name) or {}).get("sha256")
    kind = MADE[fmt]
    pointer = job_key(record.id, f"formats/result-{fmt}.sha256")
    with _one_at_a_time(record.id, fmt):
        sha = _read_pointer(storage, pointer)
        if sha is None:
            sha = _convert(storage, record, kind, pointer, job_exists)
    return job_key(record.id, f"formats/{sha}.{kind.ext}"), sha


def _read_pointer(storage: Storage, pointer: str) -> str | None:
    if not storage.exists(pointer):
        return None
    with storage.open_read(pointer) as f:
        sha = f.read().decode().strip()
    return sha if len(sha) == 64 else None


def _convert(storage: Storage, record: JobRecord, kind: Kind, pointer: str, job_exists: Callable[[], bool]) -> str:
    """Write the stored PLY as ``kind``, store it under its checksum, then the pointer; the checksum."""
    with tempfile.TemporaryDirectory(prefix="result-format-") as tmp:
        source = Path(tmp) / RESULT_PLY
        try:
            storage.get_file(job_key(record.id, RESULT_PLY), source)
        except FileNotFoundError:
            raise HTTPException(410, "the job's files are gone from storage (was it deleted?)") from None
        try:
            cloud = read_scan(source, fmt="ply", min_points=1)
            made = Path(tmp) / f"result.{kind.ext}"
            extra = attributes_for(kind.ext, cloud.attributes)
            write_scan(made, cloud.points, cloud.normals, fmt=kind.ext, ascii=kind.ascii, extra=extra)
        except ScanError as exc:
            raise HTTPException(503, f"the result could not be written as {kind.ext.upper()}: {exc}") from None
        sha = file_sha256(made)
        key = job_key(record.id, f"formats/{sha}.{kind.ext}")
        if not write_cache(storage, record.id, {key: made, pointer: sha.encode()}, job_exists):
            if not job_exists():
                raise HTTPException(410, "the job was deleted while its result was being converted")
            raise HTTPException(503, f"no room in storage to keep the result as {kind.ext.upper()}; try again later")
    return sha
