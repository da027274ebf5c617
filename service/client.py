"""The scanning station's client: a small httpx class and ``selfsample submit``.

A station's network drops, a server restarts; the client is where that is
absorbed, so station scripts need no retry logic of their own:

* every request is retried on connection errors, timeouts and 5xx/429
  answers, with exponential backoff and jitter (``Retry-After`` honoured);
* the upload carries an ``Idempotency-Key`` (one per submission, the same on
  every retry), so a POST whose answer was lost never trains twice;
* waiting polls at the pace the server's ``Retry-After`` asks for;
* downloads are written to a temporary file and renamed, so ``-o`` never
  leaves half a cloud behind.

Errors the server gives a reason for (a rejected file, bad parameters, a
failed job) surface as :class:`ApiError` / :class:`JobFailed` carrying that
reason, which ``selfsample submit`` prints before exiting non-zero.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Iterator

import httpx

TERMINAL = {"succeeded", "failed", "canceled"}
RETRY_STATUS = {429, 500, 502, 503, 504}

EXIT_OK = 0
EXIT_JOB_FAILED = 1
EXIT_REJECTED = 2
EXIT_UNREACHABLE = 3


class ApiError(Exception):
    """The server answered with an error; ``reason`` is its explanation."""

    def __init__(self, status: int, reason: str) -> None:
        super().__init__(f"HTTP {status}: {reason}")
        self.status = status
        self.reason = reason


class Unreachable(Exception):
    """No usable answer after every retry (the last error is the cause)."""


class JobFailed(Exception):
    def __init__(self, job: dict[str, Any]) -> None:
        reason = job.get("error") or ("canceled" if job["state"] == "canceled" else job["state"])
        super().__init__(f"job {job['id']} {job['state']}: {reason}")
        self.job = job


def reason_of(response: httpx.Response) -> str:
    """The server's ``detail`` as one readable line (FastAPI errors are strings or lists)."""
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

    def __enter__(self) -> "SelfsampleClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    # -- plumbing -------------------------------------------------------------

    def _request(self, method: str, url: str, *, make_files: Callable[[], Any] | None = None, **kwargs) -> httpx.Response:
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
        if retry_after and retry_after.isdigit():
            delay = max(delay, float(retry_after))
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
            hint = response.headers.get("retry-after")
            time.sleep(poll if poll is not None else min(float(hint) if hint and hint.isdigit() else 2.0, 2.0))

    def download(self, job_id: str, out: str | Path, fmt: str | None = None) -> Path:
        """Fetch the result into ``out`` (format from ``fmt`` or the file's extension)."""
        out = Path(out)
        fmt = fmt or ("xyz" if out.suffix.lower() in (".xyz", ".txt", ".pts") else "ply")
        out.parent.mkdir(parents=True, exist_ok=True)
        for attempt in range(self.retries + 1):
            fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".part")
            try:
                with os.fdopen(fd, "wb") as f:
                    with self.http.stream("GET", f"/v1/jobs/{job_id}/result", params={"format": fmt}) as r:
                        if r.status_code >= 400:
                            r.read()
                            if r.status_code in RETRY_STATUS and attempt < self.retries:
                                raise _Retry(r.headers.get("retry-after"))
                            raise ApiError(r.status_code, reason_of(r))
                        for chunk in r.iter_bytes(1024 * 1024):
                            f.write(chunk)
                os.replace(tmp, out)
                return out
            except (httpx.TransportError, _Retry) as exc:
                Path(tmp).unlink(missing_ok=True)
                if attempt == self.retries:
                    raise Unreachable(f"download of {job_id} failed: {exc}") from exc
                self._sleep(attempt, getattr(exc, "retry_after", None))
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        raise AssertionError("unreachable")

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
        if hasattr(handle, "close"):
            handle.close()


# -- `selfsample submit` --------------------------------------------------------


def add_submit_parser(subparsers: Any) -> None:
    """``selfsample submit SCAN --server URL ...`` (the lead's CLI calls this)."""
    p = subparsers.add_parser(
        "submit",
        help="send a scan to a selfsample server (and wait for the result)",
        description="Upload a scan as a consolidation job; with --wait or -o, follow it and download the result.",
    )
    p.add_argument("scan", type=Path, help="the scan: .ply, or .xyz/.txt/.pts/.csv text")
    p.add_argument("--server", default=os.environ.get("SELFSAMPLE_SERVER"),
                   help="base URL of the server (env SELFSAMPLE_SERVER)")
    p.add_argument("--api-key", default=os.environ.get("SELFSAMPLE_API_KEY"),
                   help="API key (env SELFSAMPLE_API_KEY)")
    p.add_argument("--wait", action="store_true", help="wait until the job has finished")
    p.add_argument("-o", "--output", type=Path, help="write the result here (implies --wait)")
    p.add_argument("--format", choices=["ply", "xyz"], help="result format (default: from -o's extension)")
    p.add_argument("--scan-format", choices=["ply", "xyz"], help="format of SCAN when its name does not say")
    p.add_argument("--idempotency-key", help="reuse a key to make a resubmission return the same job")
    p.add_argument("--timeout", type=float, default=None, help="give up waiting after this many seconds")
    p.add_argument("--retries", type=int, default=6, help="retries on connection errors and 5xx (default 6)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    from selfsample.cli import add_job_options

    names = add_job_options(p)
    p.set_defaults(func=run_submit, _job_fields=names)


def run_submit(args: argparse.Namespace) -> int:
    if not args.server:
        print("selfsample submit: --server URL is required (or set SELFSAMPLE_SERVER)", file=sys.stderr)
        return EXIT_REJECTED
    params = {name: getattr(args, name) for name in args._job_fields if getattr(args, name) is not None}
    try:
        with SelfsampleClient(args.server, args.api_key, retries=args.retries) as client:
            job = client.submit(args.scan, params, idempotency_key=args.idempotency_key,
                                scan_format=args.scan_format)
            print(job["id"])
            if not (args.wait or args.output):
                return EXIT_OK
            with _ProgressBar(disabled=args.quiet) as bar:
                job = client.wait(job["id"], timeout=args.timeout, on_update=bar.update)
            _summary(job)
            if args.output:
                out = client.download(job["id"], args.output, args.format)
                print(f"wrote {out}", file=sys.stderr)
            return EXIT_OK
    except FileNotFoundError as exc:
        print(f"selfsample submit: {exc}", file=sys.stderr)
        return EXIT_REJECTED
    except ApiError as exc:
        print(f"selfsample submit: the server refused (HTTP {exc.status}): {exc.reason}", file=sys.stderr)
        return EXIT_REJECTED
    except JobFailed as exc:
        print(f"selfsample submit: {exc}", file=sys.stderr)
        return EXIT_JOB_FAILED
    except (Unreachable, TimeoutError) as exc:
        print(f"selfsample submit: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except KeyboardInterrupt:
        print("selfsample submit: interrupted; the job keeps running on the server", file=sys.stderr)
        return 130


def _summary(job: dict[str, Any]) -> None:
    r = job.get("result") or {}
    resumed = f", resumed from iteration {r['resumed_from']}" if r.get("resumed_from") else ""
    print(
        f"job {job['id']} succeeded: {r.get('points')} points after {r.get('iterations')} iterations "
        f"({r.get('stop_reason')}, {r.get('train_seconds', 0):.1f} s training{resumed})",
        file=sys.stderr,
    )


class _ProgressBar:
    """A tqdm bar over training iterations, fed from polled job states."""

    def __init__(self, disabled: bool) -> None:
        self.disabled = disabled
        self.bar = None

    def __enter__(self) -> "_ProgressBar":
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()

    def update(self, job: dict[str, Any]) -> None:
        if self.disabled:
            return
        from tqdm import tqdm

        progress = job.get("progress") or {}
        total = progress.get("max_iterations") or None
        if self.bar is None:
            self.bar = tqdm(total=total, unit="it", file=sys.stderr, dynamic_ncols=True)
        if total and self.bar.total != total:
            self.bar.total = total
        self.bar.n = progress.get("iteration") or 0
        post = {"state": job["state"]}
        if progress.get("loss") is not None:
            post["loss"] = f"{progress['loss']:.4g}"
        if progress.get("novelty") is not None:
            post["novelty"] = f"{progress['novelty']:.3g}"
        self.bar.set_postfix(post, refresh=False)
        self.bar.refresh()


def main(argv: list[str] | None = None) -> int:
    """``python -m service.client submit ...`` (the same as ``selfsample submit``)."""
    parser = argparse.ArgumentParser(prog="selfsample")
    add_submit_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
