"""Progress that tells the truth, and results a station can trust: through real HTTP, a real
redis-server and a real ``rq worker``, on one job whose time budget, not its iteration cap, ends it."""

from __future__ import annotations

import hashlib
import threading

import httpx
import pytest
import uvicorn

from harness.jobs import TINY_JOB
from harness.ports import free_port
from harness.shapes import write_cube
from harness.waiting import wait_until
from service.client import ChecksumMismatch, SelfsampleClient

pytestmark = pytest.mark.slow

BUDGET = 4.0
BUDGET_JOB = {**TINY_JOB, "max_iterations": "20000", "time_budget": str(BUDGET), "eval_interval": "100000"}
"""No novelty evaluations, so nothing but the 4 s budget stops it (at a few hundred of 20000 iterations)."""


@pytest.fixture(scope="module")
def budget_job(api, workers, tmp_path_factory):
    """The job run to the end, with every progress the API showed while it trained."""
    workers.start()
    scan = write_cube(tmp_path_factory.mktemp("scan") / "cube.ply")
    seen = []
    with api.client() as c:
        job = c.post("/v1/jobs", files={"file": ("cube.ply", scan.read_bytes())}, data=BUDGET_JOB).json()

        def finished():
            now = c.get(f"/v1/jobs/{job['id']}").json()
            if now["state"] == "training" and now["progress"]:
                seen.append(now["progress"])
            return now if now["state"] in ("succeeded", "failed", "canceled") else None

        done = wait_until(finished, 180, interval=0.2, what="the budget job to finish")
    assert done["state"] == "succeeded", done
    return done, seen


def test_progress_while_training_is_the_share_of_the_time_budget(budget_job):
    job, seen = budget_job
    assert job["result"]["stop_reason"] == "time_budget"
    late = [p for p in seen if p["elapsed"] > 1.0 and p["stop_reason"] is None]
    assert late, seen
    for p in late:
        assert p["iteration"] / p["max_iterations"] < 0.05  # by iterations it would read ~0%
        # the step that crosses the budget can report elapsed a little past it: the share stops at 1
        assert p["fraction"] == pytest.approx(min(p["elapsed"] / BUDGET, 1.0), abs=1e-6)
        assert p["remaining"] == pytest.approx(max(BUDGET - p["elapsed"], 0.0), abs=1e-6)
        assert p["time_budget"] == BUDGET
    assert job["progress"]["fraction"] == 1.0 and job["progress"]["remaining"] == 0.0


def test_result_download_carries_its_sha256_as_etag_and_in_the_summary(api, budget_job):
    job, _ = budget_job
    with api.client() as c:
        for fmt in ("ply", "xyz"):
            r = c.get(f"/v1/jobs/{job['id']}/result", params={"format": fmt})
            digest = hashlib.sha256(r.content).hexdigest()
            assert r.status_code == 200 and r.headers["etag"] == f'"{digest}"'
            assert job["result"]["sha256"][f"result.{fmt}"] == digest
            assert r.headers["accept-ranges"] == "bytes"
        curve = c.get(f"/v1/jobs/{job['id']}/artifacts/curve")
        assert curve.headers["etag"] == f'"{hashlib.sha256(curve.content).hexdigest()}"'


def test_range_requests_get_206_with_the_bytes_asked_for(api, budget_job):
    job, _ = budget_job
    url = f"/v1/jobs/{job['id']}/result"
    with api.client() as c:
        whole = c.get(url).content
        part = c.get(url, headers={"Range": "bytes=100-199"})
        assert part.status_code == 206
        assert part.headers["content-range"] == f"bytes 100-199/{len(whole)}"
        assert part.content == whole[100:200]
        tail = c.get(url, headers={"Range": f"bytes={len(whole) - 10}-"})
        assert tail.status_code == 206 and tail.content == whole[-10:]
        past = c.get(url, headers={"Range": f"bytes={len(whole) + 5}-"})
        assert past.status_code == 416 and past.headers["content-range"] == f"bytes */{len(whole)}"


def test_range_refusals_are_problems_like_every_other_error(api, budget_job):
    job, _ = budget_job
    url = f"/v1/jobs/{job['id']}/result"
    with api.client() as c:
        size = len(c.get(url).content)
        past = c.get(url, headers={"Range": f"bytes={size + 5}-"})
        units = c.get(url, headers={"Range": "items=0-5"})
        garbled = c.get(url, headers={"Range": "bytes=oops"})
    assert past.status_code == 416 and past.headers["content-range"] == f"bytes */{size}"
    assert units.status_code == garbled.status_code == 400
    for r in (past, units, garbled):
        assert r.headers["content-type"] == "application/problem+json", r.text
        assert r.json()["status"] == r.status_code and r.json()["detail"]
        assert r.headers["content-security-policy"] == "default-src 'none'; frame-ancestors 'none'"
    assert f"past the end of the file ({size} bytes)" in past.json()["detail"]
    assert "Only support bytes range" in units.json()["detail"]
    assert "malformed Range header" in garbled.json()["detail"]


def test_if_none_match_with_the_etag_answers_304_without_a_body(api, budget_job):
    job, _ = budget_job
    url = f"/v1/jobs/{job['id']}/result"
    with api.client() as c:
        etag = c.get(url).headers["etag"]
        same = c.get(url, headers={"If-None-Match": etag})
        assert same.status_code == 304 and same.content == b"" and same.headers["etag"] == etag
        other = c.get(url, headers={"If-None-Match": '"' + "0" * 64 + '"'})
        assert other.status_code == 200 and other.content


def test_client_download_checks_the_sha256_and_writes_the_file(api, budget_job, tmp_path):
    job, _ = budget_job
    out = tmp_path / "dense.ply"
    with SelfsampleClient(api.url, "test-key") as client:
        client.download(job["id"], out, sha256=job["result"]["sha256"]["result.ply"])
        client.download(job["id"], tmp_path / "by-etag.xyz")  # no checksum given: the ETag's
    assert hashlib.sha256(out.read_bytes()).hexdigest() == job["result"]["sha256"]["result.ply"]
    assert hashlib.sha256((tmp_path / "by-etag.xyz").read_bytes()).hexdigest() == job["result"]["sha256"]["result.xyz"]


class CuttingProxy:
    """Forwards to the API, but the first result download loses its connection half-way."""

    def __init__(self, upstream: str) -> None:
        self.upstream = upstream
        self.cuts = 1
        self.ranges: list[str | None] = []

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return
        headers = {k.decode(): v.decode() for k, v in scope["headers"] if k.decode() not in ("host",)}
        async with httpx.AsyncClient(base_url=self.upstream, timeout=30) as client:
            r = await client.get(scope["path"], params=scope["query_string"].decode(), headers=headers)
        body = r.content
        if scope["path"].endswith("/result"):
            self.ranges.append(headers.get("range"))
        out_headers = [
            (k.encode(), v.encode())
            for k, v in r.headers.items()
            if k in ("content-length", "content-range", "etag", "content-type", "accept-ranges")
        ]
        await send({"type": "http.response.start", "status": r.status_code, "headers": out_headers})
        if scope["path"].endswith("/result") and self.cuts:
            self.cuts -= 1
            await send({"type": "http.response.body", "body": body[: len(body) // 2], "more_body": True})
            raise ConnectionResetError("the station's link dropped")
        await send({"type": "http.response.body", "body": body})


@pytest.fixture
def cutting_proxy(api):
    proxy = CuttingProxy(api.url)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(proxy, host="127.0.0.1", port=port, log_level="critical"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_until(lambda: server.started, 20, what="the proxy to start")
    yield proxy, f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(10)


def test_a_dropped_download_resumes_with_a_range_request(budget_job, cutting_proxy, tmp_path):
    job, _ = budget_job
    proxy, url = cutting_proxy
    out = tmp_path / "resumed.ply"
    with SelfsampleClient(url, "test-key", backoff=0.05) as client:
        client.download(job["id"], out, sha256=job["result"]["sha256"]["result.ply"])
    assert proxy.ranges[0] is None and proxy.ranges[1].startswith("bytes=") and proxy.ranges[1] != "bytes=0-"
    assert hashlib.sha256(out.read_bytes()).hexdigest() == job["result"]["sha256"]["result.ply"]
    assert not list(tmp_path.glob(".*.part"))


def test_a_download_that_does_not_match_its_checksum_fails_and_writes_nothing(api, budget_job, tmp_path):
    job, _ = budget_job
    stored = api.storage_root / "jobs" / job["id"] / "result.xyz"
    original = stored.read_bytes()
    other = b"1" if original[-2:-1] == b"0" else b"0"  # a digit the file does not end with
    stored.write_bytes(original[:-2] + other + b"\n")  # the stored file rotted after its checksum was taken
    out = tmp_path / "dense.xyz"
    try:
        with SelfsampleClient(api.url, "test-key") as client, pytest.raises(ChecksumMismatch) as err:
            client.download(job["id"], out)
    finally:
        stored.write_bytes(original)
    assert "corrupt" in str(err.value) and job["result"]["sha256"]["result.xyz"] in str(err.value)
    assert not out.exists() and not list(tmp_path.glob(".*.part"))
