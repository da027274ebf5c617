"""Receiving a scan upload: stream it to disk with a byte limit, then check it.

The body is parsed as it arrives (``python-multipart``'s push parser): the
``file`` part goes straight into a staging file while its SHA-256 is
computed, the other parts are the job's parameters. Nothing holds the whole
body in memory, and counting stops the upload at the limit: a declared
``Content-Length`` over the limit is refused before a byte is read, a
chunked body as soon as it passes it.

Only when the upload is complete, its parameters valid and the file parsed
by :func:`selfsample.io.read_scan` does a job get created, so a bad upload
leaves neither a job nor a file behind (the staging file is always removed).
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import anyio
from fastapi import HTTPException, Request
from pydantic import ValidationError
from python_multipart.multipart import MultipartParser, parse_options_header

from selfsample.io import PointCloud, ScanError, detect_format, read_scan
from worker import callback_urls
from worker.request import JobRequest
from worker.settings import Settings
from worker.storage import DISK_FULL_ERRNOS

if TYPE_CHECKING:
    from python_multipart.multipart import MultipartCallbacks

FILE_FIELD = "file"
FORMAT_FIELD = "format"
MAX_FIELDS = 64
MAX_FIELD_BYTES = 8 * 1024
FORM_OVERHEAD = 64 * 1024
"""Bytes allowed on top of the file limit for the parameters and multipart framing."""
STALE_UPLOAD_SECONDS = 3600
"""A staging file untouched this long belongs to an upload that can no longer finish."""
DRAIN_LIMIT = 32 * 1024 * 1024
"""Past the limit, read and drop at most this much more, so the client can read the 413."""


class UploadRejected(HTTPException):
    """An upload refused with a status and a reason for the person who sent it."""

    def __init__(self, status_code: int, detail: Any, reason: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(status_code=status_code, detail=detail, headers=headers)
        self.reason = reason


@dataclass
class StagedUpload:
    """A complete upload on the API's local disk, not yet checked."""

    path: Path
    filename: str | None = None
    size: int = 0
    sha256: str = ""
    fields: dict[str, str] = field(default_factory=dict)

    def discard(self) -> None:
        self.path.unlink(missing_ok=True)


@dataclass
class CheckedUpload:
    """An upload whose parameters and scan passed every check."""

    staged: StagedUpload
    params: JobRequest
    format: str
    cloud_summary: dict[str, Any]

    def fingerprint(self) -> str:
        """Same file and same parameters -> same fingerprint (for Idempotency-Key reuse)."""
        canon = self.params.model_dump_json(exclude_unset=True)
        return hashlib.sha256(f"{self.staged.sha256}:{self.format}:{canon}".encode()).hexdigest()


class _FormSink:
    """Callbacks for the push parser: one file part into a file, the rest into fields."""

    def __init__(self, out: IO[bytes], charset: str) -> None:
        self.out = out
        self.charset = charset
        self.hasher = hashlib.sha256()
        self.file_bytes = 0
        self.filename: str | None = None
        self.has_file = False
        self.fields: dict[str, str] = {}
        self.pending: list[bytes] = []
        self._header_name = b""
        self._header_value = b""
        self._disposition = b""
        self._name: str | None = None
        self._is_file = False
        self._data = bytearray()

    def callbacks(self) -> MultipartCallbacks:
        return {
            "on_part_begin": self.on_part_begin,
            "on_part_data": self.on_part_data,
            "on_part_end": self.on_part_end,
            "on_header_field": self.on_header_field,
            "on_header_value": self.on_header_value,
            "on_header_end": self.on_header_end,
            "on_headers_finished": self.on_headers_finished,
        }

    def on_part_begin(self) -> None:
        self._disposition = b""
        self._name = None
        self._is_file = False
        self._data = bytearray()

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_name += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def on_header_end(self) -> None:
        if self._header_name.lower() == b"content-disposition":
            self._disposition = self._header_value
        self._header_name = b""
        self._header_value = b""

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self._disposition)
        if b"name" not in options:
            raise UploadRejected(400, "a multipart part has no name", "malformed")
        self._name = options[b"name"].decode(self.charset, "replace")
        self._is_file = b"filename" in options
        if self._is_file:
            if self._name != FILE_FIELD:
                raise UploadRejected(
                    422, f"unexpected file in field {self._name!r}: send the scan in {FILE_FIELD!r}", "field"
                )
            if self.has_file:
                raise UploadRejected(422, "send exactly one scan per job", "field")
            self.has_file = True
            self.filename = client_file_name(options[b"filename"].decode(self.charset, "replace"))
        elif len(self.fields) >= MAX_FIELDS:
            raise UploadRejected(422, f"too many form fields (at most {MAX_FIELDS})", "field")

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        chunk = data[start:end]
        if self._is_file:
            self.hasher.update(chunk)
            self.file_bytes += len(chunk)
            self.pending.append(chunk)
        else:
            if len(self._data) + len(chunk) > MAX_FIELD_BYTES:
                raise UploadRejected(422, f"form field {self._name!r} is too long", "field")
            self._data.extend(chunk)

    def on_part_end(self) -> None:
        if not self._is_file and self._name is not None:
            if self._name in self.fields:
                raise UploadRejected(422, f"form field {self._name!r} given twice", "field")
            self.fields[self._name] = self._data.decode(self.charset, "replace")


MAX_NAME_CHARS = 255


def client_file_name(raw: str) -> str:
    """The station's file name as data to show: its last path component (``/`` or ``\\``,
    since Windows clients send ``C:\\scans\\a.ply``), without control characters
    (a CR/LF or NUL would end up in logs and headers), at most 255 characters.
    It is never used as a path: the scan is stored as ``jobs/<id>/input.<fmt>``."""
    name = re.split(r"[/\\]", raw)[-1]
    name = "".join(c for c in name if c.isprintable()).strip()
    return name[-MAX_NAME_CHARS:]


async def receive_upload(request: Request, settings: Settings, staging_dir: Path) -> StagedUpload:
    """Stream a multipart upload into a staging file; raises UploadRejected."""
    content_type = request.headers.get("content-type", "")
    kind, options = parse_options_header(content_type)
    if kind != b"multipart/form-data" or b"boundary" not in options:
        raise UploadRejected(
            415, "send the scan as multipart/form-data with the file in the field 'file'", "content_type"
        )
    limit = settings.max_upload_bytes + FORM_OVERHEAD
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise UploadRejected(413, _too_large(settings), "too_large")
    charset = options.get(b"charset", b"utf-8").decode("latin-1")
    try:
        staging_dir.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=staging_dir, prefix="upload-", suffix=".part")
    except OSError as exc:
        raise _write_failed(exc) from None
    staged = StagedUpload(path=Path(name))
    try:
        try:
            with os.fdopen(fd, "wb") as out:
                sink = _FormSink(out, charset)
                await _parse(request.stream(), options[b"boundary"], sink, out, limit, settings)
        except OSError as exc:  # the final flush on close
            raise _write_failed(exc) from None
        if sink.file_bytes > settings.max_upload_bytes:
            raise UploadRejected(413, _too_large(settings), "too_large")
        if not sink.has_file:
            raise UploadRejected(422, "no scan: send the file in the multipart field 'file'", "no_file")
        staged.filename = sink.filename
        staged.size = sink.file_bytes
        staged.sha256 = sink.hasher.hexdigest()
        staged.fields = sink.fields
        return staged
    except BaseException:
        staged.discard()
        raise


async def _parse(
    stream: AsyncIterator[bytes], boundary: bytes, sink: _FormSink, out: IO[bytes], limit: int, settings: Settings
) -> None:
    parser = MultipartParser(boundary, sink.callbacks())
    received = 0
    async for chunk in stream:
        received += len(chunk)
        if received > limit:
            await _drain(stream, DRAIN_LIMIT)
            raise UploadRejected(413, _too_large(settings), "too_large")
        try:
            parser.write(chunk)
        except UploadRejected:
            await _drain(stream, DRAIN_LIMIT)
            raise
        except Exception as exc:  # the parser's own errors: malformed multipart
            raise UploadRejected(400, f"malformed multipart body: {exc}", "malformed") from None
        if sink.pending:
            data = b"".join(sink.pending)
            sink.pending.clear()
            try:
                await anyio.to_thread.run_sync(out.write, data)
            except OSError as exc:
                await _drain(stream, DRAIN_LIMIT)
                raise _write_failed(exc) from None
    try:
        parser.finalize()
    except Exception as exc:
        raise UploadRejected(400, f"malformed multipart body: {exc}", "malformed") from None


async def _drain(stream: AsyncIterator[bytes], budget: int) -> None:
    """Read and drop what the client is still sending, up to ``budget`` bytes."""
    try:
        async for chunk in stream:
            budget -= len(chunk)
            if budget <= 0:
                return
    except Exception:
        return


def sweep_stale_uploads(staging_dir: Path, older_than: float = STALE_UPLOAD_SECONDS) -> int:
    """Remove staging files an API process left when it was killed mid-upload.

    A live upload rewrites its file as bytes arrive, so only files untouched
    for ``older_than`` seconds go: another API process on the same disk may
    be receiving one right now. Returns how many were removed.
    """
    cutoff = time.time() - older_than
    removed = 0
    for path in staging_dir.glob("upload-*.part") if staging_dir.is_dir() else []:
        try:
            if path.stat().st_mtime < cutoff:
                path.unlink()
                removed += 1
        except FileNotFoundError:
            continue
    return removed


def _write_failed(exc: OSError) -> Exception:
    """A full staging disk is the server's state, not the client's fault: 507, and say so."""
    if exc.errno in DISK_FULL_ERRNOS:
        return UploadRejected(
            507,
            "the server's disk is full, so it cannot receive this upload; nothing was queued, try again later",
            "disk_full",
        )
    return exc


def _too_large(settings: Settings) -> str:
    return f"the upload is larger than this server's limit of {settings.max_upload_bytes} bytes"


def check_upload(staged: StagedUpload, settings: Settings) -> CheckedUpload:
    """Validate the parameters and parse the scan; raises UploadRejected (blocking: run in a thread)."""
    fields = {k: v for k, v in staged.fields.items() if v.strip() != ""}
    fmt_given = fields.pop(FORMAT_FIELD, None)
    try:
        params = JobRequest.model_validate(fields)
    except ValidationError as exc:
        raise UploadRejected(422, _param_errors(exc), "params") from None
    if params.points is not None and params.points > settings.max_output_points:
        raise UploadRejected(
            422,
            [_error("points", f"at most {settings.max_output_points} output points on this server")],
            "params",
        )
    if params.callback_url is not None:
        refused = callback_urls.refusal(params.callback_url, settings)
        if refused:
            raise UploadRejected(422, [_error("callback_url", refused)], "params")
    try:
        fmt = detect_format(staged.path, fmt_given, name=staged.filename or "upload")
        cloud = read_scan(staged.path, fmt=fmt, max_points=settings.max_points)
    except ScanError as exc:
        message = str(exc).replace(staged.path.name, staged.filename or "upload")
        raise UploadRejected(422, [_error(FILE_FIELD, message)], "scan") from None
    return CheckedUpload(staged=staged, params=params, format=fmt, cloud_summary=summarise(cloud))


def summarise(cloud: PointCloud) -> dict[str, Any]:
    pts = cloud.points
    return {
        "points": int(pts.shape[0]),
        "has_normals": cloud.normals is not None,
        "scans": cloud.scans,
        "attributes": sorted(cloud.attributes),
        "bbox_min": pts.min(axis=0).tolist(),
        "bbox_max": pts.max(axis=0).tolist(),
    }


def _error(field_name: str, message: str, kind: str = "value_error") -> dict[str, Any]:
    return {"loc": ["body", field_name], "msg": message, "type": kind}


def _param_errors(exc: ValidationError) -> list[dict[str, Any]]:
    """Pydantic's errors in FastAPI's shape, one per form field, readable as they stand."""
    errors = []
    for err in exc.errors(include_url=False, include_context=False, include_input=False):
        loc = [str(p) for p in err["loc"]]
        name = loc[0] if loc else "params"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = f"unknown job parameter {name!r}"
        errors.append({"loc": ["body", *loc] if loc else ["body"], "msg": msg, "type": err["type"]})
    return errors
