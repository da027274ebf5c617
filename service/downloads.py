"""One job file as an HTTP download: an ``ETag`` a station can check, ``Range`` to resume.

A consolidated cloud can be gigabytes on a station's unreliable link, so
the download must be verifiable and resumable:

* ``ETag`` is the file's SHA-256, computed by the worker when it stored the
  file (the job's result summary keeps it too); ``If-None-Match`` with it
  answers 304, so a station that already has the file fetches nothing;
* on local storage Starlette's :class:`FileResponse` serves ``Range``
  (206 with ``Content-Range``, ``If-Range`` against the ETag); its refusals,
  416 with ``Content-Range: bytes */size`` for a range past the end and 400
  for a malformed ``Range``, are answered as problems like every other error
  (:class:`ProblemFileResponse`). S3 objects are streamed whole
  (``Accept-Ranges: none``), with the same ETag.
"""

from __future__ import annotations

from collections.abc import Iterator

from fastapi import HTTPException, Request, Response
from fastapi.responses import FileResponse, StreamingResponse
from starlette.concurrency import iterate_in_threadpool
from starlette.datastructures import Headers
from starlette.responses import MalformedRangeHeader, RangeNotSatisfiable
from starlette.types import Receive, Scope, Send

from service.problems import problem
from service.schemas import Responses
from worker.storage import LocalStorage, Storage

CHUNK = 1024 * 1024

#: For the route's OpenAPI ``responses``.
DOWNLOAD_RESPONSES: Responses = {
    206: {"description": "the requested byte range (local storage; `Range: bytes=a-b`)"},
    304: {"description": "`If-None-Match` names the file's ETag: the caller has it already"},
    400: {"description": "a malformed `Range` header (local storage)"},
    416: {"description": "the requested range starts past the end of the file (`Content-Range: bytes */size`)"},
}


class ProblemFileResponse(FileResponse):
    """Starlette's FileResponse, whose Range refusals (400, 416) are problems, not text/plain.

    The range is checked here first with Starlette's own parser, under the same
    conditions FileResponse applies it (GET/HEAD, an ``If-Range`` that matches),
    so what is served, or refused, does not change; only the refusal's shape does.
    """

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        refusal = self._range_refusal(scope)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        await super().__call__(scope, receive, send)

    def _range_refusal(self, scope: Scope) -> Response | None:
        headers = Headers(scope=scope)
        http_range, if_range = headers.get("range"), headers.get("if-range")
        if (
            http_range is None
            or self.stat_result is None
            or scope.get("method", "GET").upper() not in ("GET", "HEAD")
            or (if_range is not None and not self._should_use_range(if_range))
        ):
            return None
        size = self.stat_result.st_size
        try:
            self._parse_range_header(http_range, size)
        except MalformedRangeHeader as exc:
            reason = exc.content.rstrip(".")
            return problem(400, f"malformed Range header ({reason}); send e.g. `Range: bytes=0-1023`")
        except RangeNotSatisfiable:
            detail = f"the requested range starts past the end of the file ({size} bytes)"
            return problem(416, detail, headers={"Content-Range": f"bytes */{size}"})
        return None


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
        return ProblemFileResponse(path, stat_result=stat, media_type=media_type, headers=headers)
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
