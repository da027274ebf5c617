"""The scanning station's client library: a small httpx class, :class:`SelfsampleClient`.

A station's network drops, a server restarts; the client is where that is
absorbed, so station scripts need no retry logic of their own:

* every request is retried on connection errors, timeouts and 5xx/429
  answers, with exponential backoff and jitter (``Retry-After`` honoured);
* the upload carries an ``Idempotency-Key`` (one per submission, the same on
  every retry), so a POST whose answer was lost never trains twice;
* waiting polls at the pace the server's ``Retry-After`` asks for (kept
  between ``POLL_FLOOR`` and ``POLL_CEILING`` seconds);
* downloads are written to a temporary file, resumed with ``Range`` after a
  dropped connection, checked against the file's SHA-256 (the job's result
  summary, else the download's ``ETag``) and only then renamed, so ``-o``
  never leaves half a cloud, or a corrupt one, behind; an output that
  already holds the result (the same SHA-256) is not fetched again.

Errors the server gives a reason for (a rejected file, bad parameters, a
failed job) surface as :class:`ApiError` / :class:`JobFailed` carrying that
reason, which ``selfsample submit`` (:mod:`service.submit`) prints before
exiting non-zero.
"""

from __future__ import annotations

import os
import random
import re
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from email.utils import parsedate_to_datetime
from pathlib import Path
from typing import Any

import httpx

from worker.keys import MESH_FILES, result_format_of
from worker.storage import file_sha256

TERMINAL = {"succeeded", "failed", "canceled"}
RETRY_STATUS = {429, 500, 502, 503, 504}

POLL_DEFAULT = 2.0  # seconds between polls when the server gives no Retry-After
POLL_FLOOR = 0.5  # never poll faster than this, whatever a server says
POLL_CEILING = 30.0  # nor slower: a finished job is noticed within this

_SHA256_ETAG = re.compile(r'(?:W/)?"([0-9a-f]{64})"')


class ApiError(Exception):
    """The server answered with an error; ``reason`` is its explanation."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(f"HTTP {status}: {reason}")
        self.status = status
        self.reason = reason


class Unreachable(Exception):
    """No usable answer after every retry (the last error is the cause)."""


class ChecksumMismatch(Exception):
    """A downloaded file is not the file the server stored (nothing was written)."""


class JobFailed(Exception):
    def __init__(self, job: dict[str, Any]) -> None:
        reason = job.get("error") or ("canceled" if job["state"] == "canceled" else job["state"])
        super().__init__(f"job {job['id']} {job['state']}: {reason}")
        self.job = job


def reason_of(response: httpx.Response) -> str:
    """The server's ``detail`` as one readable line: a problem's ``detail`` is one already
    (the list branch reads servers from before problem details, whose 422 listed the fields)."""
    try:
        detail = response.json().get("detail")
    except Exception:
        return response.text.strip()[:500] or response.reason_phrase
    if isinstance(detail, list):
        parts = []
        for err in detail:
            loc = [str(p) for p in err.get("loc", []) if p not in ("body", "query", "header")]
            parts.append(f"{'.'.join(loc)}: {err.get('msg')}" if loc else str(err.get("msg")))
        return "; ".join(parts)
    return str(detail)


class SelfsampleClient:
    """The job API of one server, with retries."""

    def __init__(
        self,
        server: str,
        api_key: str | None = None,
        *,
        timeout: float = 60.0,
        retries: int = 6,
        backoff: float = 0.5,
        max_backoff: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        headers = {"X-API-Key": api_key} if api_key else {}
        self.http = httpx.Client(base_url=server.rstrip("/"), headers=headers, timeout=timeout, transport=transport)
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff

    def __enter__(self) -> SelfsampleClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    # -- plumbing -------------------------------------------------------------

    def _request(
        self, method: str, url: str, *, make_files: Callable[[], Any] | None = None, **kwargs: Any
    ) -> httpx.Response:
        last: Exception | None = None
        for attempt in range(self.retries + 1):
            files = make_files() if make_files else None
            try:
                response = self.http.request(method, url, files=files, **kwargs)
            except httpx.TransportError as exc:
                last = exc
                self._sleep(attempt, None)
                continue
            finally:
                _close_files(files)
            if response.status_code in RETRY_STATUS and attempt < self.retries:
                last = ApiError(response.status_code, reason_of(response))
                self._sleep(attempt, response.headers.get("retry-after"))
                continue
            if response.status_code >= 400:
                raise ApiError(response.status_code, reason_of(response))
            return response
        if isinstance(last, ApiError):
            raise last
        raise Unreachable(f"{self.http.base_url} did not answer after {self.retries + 1} tries: {last}") from last

    def _sleep(self, attempt: int, retry_after: str | None) -> None:
        delay = min(self.max_backoff, self.backoff * 2**attempt) * (0.5 + random.random() / 2)
        hint = retry_after_seconds(retry_after)
        if hint is not None:
            delay = max(delay, min(hint, self.max_backoff))
        time.sleep(delay)

    # -- the API --------------------------------------------------------------

    def info(self) -> dict[str, Any]:
        return self._request("GET", "/v1/info").json()

    def submit(
        self,
        scan: str | Path,
        params: dict[str, Any] | None = None,
        *,
        idempotency_key: str | None = None,
        scan_format: str | None = None,
    ) -> dict[str, Any]:
        """Upload ``scan`` with job parameters; returns the job (queued)."""
        path = Path(scan)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such file")
        data = {k: _form_value(v) for k, v in (params or {}).items() if v is not None}
        if scan_format:
            data["format"] = scan_format
        key = idempotency_key or uuid.uuid4().hex
        return self._request(
            "POST",
            "/v1/jobs",
            data=data,
            headers={"Idempotency-Key": key},
            make_files=lambda: {"file": (path.name, open(path, "rb"), "application/octet-stream")},
        ).json()

    def job(self, job_id: str) -> dict[str, Any]:
        return self._request("GET", f"/v1/jobs/{job_id}").json()

    def jobs(self, state: str | None = None, limit: int = 50, offset: int = 0) -> dict[str, Any]:
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if state:
            params["state"] = state
        return self._request("GET", "/v1/jobs", params=params).json()

    def wait(
        self,
        job_id: str,
        *,
        timeout: float | None = None,
        on_update: Callable[[dict[str, Any]], None] | None = None,
        poll: float | None = None,
    ) -> dict[str, Any]:
        """Poll until the job is finished; raises JobFailed unless it succeeded."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            response = self._request("GET", f"/v1/jobs/{job_id}")
            job = response.json()
            if on_update:
                on_update(job)
            if job["state"] in TERMINAL:
                if job["state"] != "succeeded":
                    raise JobFailed(job)
                return job
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {job['state']} after {timeout} s")
            delay = poll if poll is not None else poll_delay(response.headers.get("retry-after"))
            if deadline is not None:  # one last look at the deadline rather than a whole interval past it
                delay = min(delay, max(deadline - time.monotonic(), 0.0) + 0.05)
            time.sleep(delay)

    def download(self, job_id: str, out: str | Path, fmt: str | None = None, *, sha256: str | None = None) -> Path:
        """Fetch the result into ``out`` (format from ``fmt`` or the file's extension).

        ``sha256`` is the checksum to hold the file to (``job["result"]["sha256"]``);
        without it the download's ``ETag`` is used. Raises ChecksumMismatch, and
        leaves ``out`` as it was, when the bytes do not match.
        """
        out = Path(out)
        return self._download(
            f"/v1/jobs/{job_id}/result", {"format": fmt or result_format_of(out)}, out, job_id, sha256
        )

    def download_mesh(self, job_id: str, out: str | Path) -> Path:
        """Fetch the job's mesh into ``out``, in the format its extension names
        (``.ply``, ``.obj`` or ``.stl``), held to the download's ``ETag``."""
        out = Path(out)
        fmt = out.suffix.lower().lstrip(".")
        if fmt not in MESH_FILES:
            raise ValueError(f"{out}: a mesh is written as {', '.join('.' + f for f in MESH_FILES)}")
        return self._download(f"/v1/jobs/{job_id}/mesh", {"format": fmt}, out, job_id, None)

    def _download(self, url: str, params: dict[str, str], out: Path, job_id: str, sha256: str | None) -> Path:
        """Stream ``url`` into ``out`` through a temporary file, checked against
        ``sha256`` or the download's ETag before it replaces ``out``."""
        out.parent.mkdir(parents=True, exist_ok=True)
        if sha256 and out.is_file() and file_sha256(out) == sha256:
            return out  # already there, byte for byte
        fd, tmp_name = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".part")
        os.close(fd)
        tmp = Path(tmp_name)
        try:
            etag = self._fetch(url, params, tmp, job_id)
            expected = sha256 or _sha256_of_etag(etag)
            if expected is not None:
                got = file_sha256(tmp)
                if got != expected:
                    raise ChecksumMismatch(
                        f"the download of job {job_id} is corrupt: its SHA-256 is {got}, the server stored "
                        f"{expected}; {out} was not written"
                    )
            os.replace(tmp, out)
            return out
        finally:
            tmp.unlink(missing_ok=True)

    def _fetch(self, url: str, params: dict[str, str], tmp: Path, job_id: str) -> str | None:
        """Stream ``url`` into ``tmp``, resuming with ``Range`` after a dropped
        connection (``If-Range`` makes the server start over if the file
        changed); returns the ETag."""
        etag: str | None = None
        for attempt in range(self.retries + 1):
            have = tmp.stat().st_size
            headers = {"Range": f"bytes={have}-", "If-Range": etag} if have and etag else {}
            try:
                with self.http.stream("GET", url, params=params, headers=headers) as r:
                    resumed = r.status_code == 206 and r.headers.get("content-range", "").startswith(f"bytes {have}-")
                    if headers and not resumed and r.status_code in (206, 416):
                        tmp.write_bytes(b"")  # not the range asked for: start over
                        continue
                    if r.status_code >= 400:
                        r.read()
                        if r.status_code in RETRY_STATUS and attempt < self.retries:
                            raise _Retry(r.headers.get("retry-after"))
                        raise ApiError(r.status_code, reason_of(r))
                    etag = r.headers.get("etag")
                    with open(tmp, "ab" if resumed else "wb") as f:
                        for chunk in r.iter_bytes():  # as it arrives: a cut keeps what came
                            f.write(chunk)
                return etag
            except (httpx.TransportError, _Retry) as exc:
                if attempt == self.retries:
                    raise Unreachable(f"download of {job_id} failed: {exc}") from exc
                self._sleep(attempt, getattr(exc, "retry_after", None))
        raise Unreachable(f"download of {job_id} failed: the server kept answering with other byte ranges")

    def cancel(self, job_id: str) -> dict[str, Any]:
        return self._request("POST", f"/v1/jobs/{job_id}/cancel").json()

    def delete(self, job_id: str) -> None:
        self._request("DELETE", f"/v1/jobs/{job_id}")

    def events(self, job_id: str) -> Iterator[dict[str, str]]:
        """The job's Server-Sent Events (dicts with ``event``, ``id``, ``data``) until ``end``."""
        with self.http.stream("GET", f"/v1/jobs/{job_id}/events", timeout=None) as r:
            if r.status_code >= 400:
                r.read()
                raise ApiError(r.status_code, reason_of(r))
            yield from parse_sse(r.iter_lines())


class _Retry(Exception):
    def __init__(self, retry_after: str | None) -> None:
        super().__init__("server busy")
        self.retry_after = retry_after


def retry_after_seconds(value: str | None) -> float | None:
    """A ``Retry-After`` header in seconds: delay-seconds or an HTTP date (RFC 9110 10.2.3)."""
    if not value:
        return None
    value = value.strip()
    try:
        return max(float(value), 0.0)
    except ValueError:
        pass
    try:
        when = parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(when.timestamp() - time.time(), 0.0)


def poll_delay(retry_after: str | None) -> float:
    """Seconds until the next poll: what the server asked for, within the floor and ceiling."""
    hint = retry_after_seconds(retry_after)
    return min(max(POLL_DEFAULT if hint is None else hint, POLL_FLOOR), POLL_CEILING)


def _sha256_of_etag(etag: str | None) -> str | None:
    """The checksum in a server's ETag, when it is one (a quoted 64-digit hex)."""
    match = _SHA256_ETAG.fullmatch(etag.strip()) if etag else None
    return match.group(1) if match else None


def parse_sse(lines: Iterator[str]) -> Iterator[dict[str, str]]:
    event: dict[str, str] = {}
    for line in lines:
        if line == "":
            if "data" in event:
                yield event
            event = {}
        elif not line.startswith(":"):
            name, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            event[name] = event[name] + "\n" + value if name == "data" and name in event else value


def _form_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(getattr(value, "value", value))


def _close_files(files: Any) -> None:
    for item in (files or {}).values():
        handle = item[1] if isinstance(item, tuple) else None
        if handle is not None and hasattr(handle, "close"):
            handle.close()
