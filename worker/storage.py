"""Job files behind one small interface, so API and workers need not share a disk.

Keys are ``/``-separated relative names (``jobs/<id>/result.ply``). The API
writes an upload under a key, a worker on another machine fetches it by the
same key, and writes checkpoints and results back the same way; nothing
passes local paths between machines. Every write is atomic (a temporary
object, then a rename or a single PUT), so a reader never sees half a file.
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import BinaryIO, Protocol, runtime_checkable
from urllib.parse import unquote, urlparse


class StorageError(RuntimeError):
    """The store cannot be used (unsupported URL, not writable).

    Every backend raises FileNotFoundError for a missing key and ValueError
    for a key that would escape the store, so callers handle one set of
    exceptions whatever the backend.
    """


class StorageFull(StorageError):
    """The store has no room left (a full disk or an exhausted quota); nothing partial was kept."""


DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


@runtime_checkable
class Storage(Protocol):
    """What the service needs from a file store."""

    def put_file(self, key: str, src_path: str | Path) -> None:
        """Store a copy of ``src_path`` under ``key``, atomically."""

    def put_bytes(self, key: str, data: bytes) -> None:
        """Store ``data`` under ``key``, atomically."""

    def get_file(self, key: str, dst_path: str | Path) -> None:
        """Copy ``key`` to ``dst_path`` (atomically on the local side)."""

    def open_read(self, key: str) -> BinaryIO:
        """A binary file object reading ``key``; the caller closes it."""

    def exists(self, key: str) -> bool: ...

    def size(self, key: str) -> int:
        """Size of ``key`` in bytes."""

    def delete_prefix(self, prefix: str) -> None:
        """Remove every key under ``prefix`` (a no-op when there are none)."""


def clean_key(key: str) -> str:
    """A normalised key; refuses anything that could escape the store's root."""
    if not key or key.startswith("/") or "\\" in key:
        raise ValueError(f"invalid storage key {key!r}")
    parts = PurePosixPath(key).parts
    if any(p in ("..", ".") for p in parts) or not parts:
        raise ValueError(f"invalid storage key {key!r}")
    return "/".join(parts)


class LocalStorage:
    """Files under a root directory (a local disk or a shared mount)."""

    def __init__(self, root: str | Path, create: bool = True) -> None:
        """``create=False`` leaves a missing root missing (it then holds nothing): a dry run
        (``selfsample gc --dry-run``) changes nothing, not even by making a folder."""
        self.root = Path(root).expanduser().resolve()
        if create:
            self.root.mkdir(parents=True, exist_ok=True)

    def __repr__(self) -> str:
        return f"LocalStorage({str(self.root)!r})"

    def path(self, key: str) -> Path:
        return self.root / clean_key(key)

    def put_file(self, key: str, src_path: str | Path) -> None:
        with open(src_path, "rb") as src:
            self._write(key, lambda dst: shutil.copyfileobj(src, dst, 1024 * 1024))

    def put_bytes(self, key: str, data: bytes) -> None:
        self._write(key, lambda dst: dst.write(data))

    def get_file(self, key: str, dst_path: str | Path) -> None:
        dst = Path(dst_path)
        dst.parent.mkdir(parents=True, exist_ok=True)
        with self.open_read(key) as src:
            _atomic_write(dst, lambda out: shutil.copyfileobj(src, out, 1024 * 1024))

    def open_read(self, key: str) -> BinaryIO:
        return open(self.path(key), "rb")

    def exists(self, key: str) -> bool:
        return self.path(key).is_file()

    def size(self, key: str) -> int:
        return self.path(key).stat().st_size

    def delete_prefix(self, prefix: str) -> None:
        target = self.path(prefix.rstrip("/"))
        if target.is_dir():
            shutil.rmtree(target, ignore_errors=True)
        elif target.exists():
            target.unlink(missing_ok=True)

    def _write(self, key: str, fill: Callable[[BinaryIO], object]) -> None:
        dst = self.path(key)
        try:
            dst.parent.mkdir(parents=True, exist_ok=True)
            _atomic_write(dst, fill)
        except OSError as exc:
            if exc.errno in DISK_FULL_ERRNOS:
                reason = exc.strerror or os.strerror(exc.errno)  # OSError(errno) alone carries no strerror
                raise StorageFull(f"the job storage is full ({reason.lower()})") from exc
            raise


def _atomic_write(dst: Path, fill: Callable[[BinaryIO], object]) -> None:
    """Write through a temporary file in the same directory, then rename over ``dst``."""
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as out:
            fill(out)
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, dst)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file: the checksum a job's result summary keeps for each
    file it stores, served as the download's ``ETag`` and checked by the client."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1024 * 1024):
            digest.update(block)
    return digest.hexdigest()


def probe_writable(storage: Storage) -> None:
    """Raise unless a small write and delete succeed now (what /readyz asks)."""
    key = f".probe-{uuid.uuid4().hex}"
    storage.put_bytes(key, b"ok")
    storage.delete_prefix(key)


def open_storage(url: str, create: bool = True) -> Storage:
    """The store a URL names: a plain path or ``file://`` (local), ``s3://`` (S3);
    ``create=False``: a local root that does not exist is not made."""
    parsed = urlparse(url)
    scheme = parsed.scheme.lower()
    if scheme in ("", "file"):
        path = unquote(parsed.netloc + parsed.path) if scheme == "file" else url
        return LocalStorage(path, create=create)
    if scheme == "s3":
        from worker.storage_s3 import S3Storage  # optional dependency (boto3)

        return S3Storage(url)
    raise StorageError(f"unsupported storage URL {url!r}: use a path, file:// or s3://")
