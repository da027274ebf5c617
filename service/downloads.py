"""One job file as an HTTP download: an ``ETag`` a station can check, ``Range`` to resume.

A consolidated cloud can be gigabytes on a station's unreliable link, so
the download must be verifiable and resumable:

* ``ETag`` is the file's SHA-256, computed by the worker when it stored the
  file (the job's result summary keeps it too); ``If-None-Match`` with it
  answers 304, so a station that already has the file fetches nothing;
* on local storage Starlette's :class:`FileResponse` serves ``Range``
  (206 with ``Content-Range``, 416 with ``Content-Range: bytes */size``
  for a range past the end, ``If-Range`` against the ETag); S3 objects are
  streamed whole (``Accept-Ranges: none``), with the same ETag.
"""

from __future__ import annotations

from collections.abc import Iterator

from fastapi import HTTPException, Request, Response
from fastapi.responses import FileResponse, StreamingResponse
from starlette.concurrency import iterate_in_threadpool

from worker.storage import LocalStorage, Storage

CHUNK = 1024 * 1024

#: For the route's OpenAPI ``responses``.
DOWNLOAD_RESPONSES = {
    206: {"description": "the requested byte range (local storage; `Range: bytes=a-b`)"},
    304: {"description": "`If-None-Match` names the file's ETag: the caller has it already"},
    # Starlette's own answer, empty text/plain rather than a problem (service/problems.py)
    416: {
        "description": "the requested range starts past the end of the file (`Content-Range: bytes */size`)",
        "content": {"text/plain": {}},
    },
}


def file_download(
    request: Request,
    storage: Storage,
    key: str,
    *,
    sha256: str | None,
    media_type: str,
    filename: str,
) -> Response:
    """The file under ``key``, honouring ``If-None-Match`` and (on local storage) ``Range``.

    Raises 404 when the file is missing from storage. ``sha256`` is None for
    files stored before checksums were kept: then there is no ETag.
    """
    etag = f'"{sha256}"' if sha256 else None
    if etag is not None and etag_matches(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers={"ETag": etag})
    headers = {"Content-Disposition": f'attachment; filename="{filename}"'}
    if etag is not None:
        headers["ETag"] = etag
    if isinstance(storage, LocalStorage):
        path = storage.path(key)
        try:
            stat = path.stat()
        except FileNotFoundError:
            raise _missing(key) from None
        return FileResponse(path, stat_result=stat, media_type=media_type, headers=headers)
    return _streamed(storage, key, media_type, headers)


def etag_matches(header: str | None, etag: str) -> bool:
    """Whether an ``If-None-Match`` value names ``etag`` (weak comparison, RFC 9110 13.1.2)."""
    if not header:
        return False
    tags = [t.strip() for t in header.split(",")]
    return "*" in tags or any(t.removeprefix("W/") == etag for t in tags)


def _streamed(storage: Storage, key: str, media_type: str, headers: dict[str, str]) -> StreamingResponse:
    try:
        size = storage.size(key)
        handle = storage.open_read(key)
    except FileNotFoundError:
        raise _missing(key) from None

    def chunks() -> Iterator[bytes]:
        try:
            while block := handle.read(CHUNK):
                yield block
        finally:
            handle.close()

    return StreamingResponse(
        iterate_in_threadpool(chunks()),
        media_type=media_type,
        headers={**headers, "Content-Length": str(size), "Accept-Ranges": "none"},
    )


def _missing(key: str) -> HTTPException:
    return HTTPException(404, f"the job's {key.rsplit('/', 1)[-1]} is missing from storage")
