"""The station client against a real API behind a real, deliberately unreliable proxy."""

from __future__ import annotations

import itertools
import threading
import time
from email.utils import formatdate

import httpx
import pytest
import uvicorn
from starlette.requests import Request
from starlette.responses import Response

from harness.jobs import TINY_JOB
from harness.ports import free_port
from harness.shapes import write_cube
from harness.waiting import wait_until
from service.client import POLL_CEILING, POLL_DEFAULT, POLL_FLOOR, ApiError, SelfsampleClient, poll_delay


class LossyProxy:
    """Forwards to the API, but first answers 503 once, then loses one answer (502) after
    forwarding: the station's POST reached the server, the station never heard back."""

    def __init__(self, upstream: str) -> None:
        self.upstream = upstream
        self.refuse = 1
        self.lose = 1
        self.posts: list[str | None] = []

    async def __call__(self, scope, receive, send) -> None:
        request = Request(scope, receive)
        body = await request.body()
        is_post = request.method == "POST" and request.url.path == "/v1/jobs"
        if is_post:
            self.posts.append(request.headers.get("idempotency-key"))
            if self.refuse:
                self.refuse -= 1
                await Response("busy", status_code=503)(scope, receive, send)
                return
        headers = {k: v for k, v in request.headers.items() if k.lower() not in ("host", "content-length")}
        async with httpx.AsyncClient(base_url=self.upstream, timeout=30) as client:
            upstream = await client.request(
                request.method, request.url.path, params=request.query_params, content=body, headers=headers
            )
        if is_post and self.lose:
            self.lose -= 1
            await Response("upstream answer lost", status_code=502)(scope, receive, send)
            return
        await Response(
            upstream.content, upstream.status_code, headers={"content-type": upstream.headers.get("content-type", "")}
        )(scope, receive, send)


@pytest.fixture
def proxy(api):
    lossy = LossyProxy(api.url)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(lossy, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_until(lambda: server.started, 20, what="the proxy to start")
    yield lossy, f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(10)


def test_retried_upload_after_lost_answers_creates_exactly_one_job(api, proxy, tmp_path):
    lossy, url = proxy
    scan = write_cube(tmp_path / "cube.ply")
    with api.client() as direct:
        before = direct.get("/v1/jobs").json()["total"]
    with SelfsampleClient(url, "test-key", backoff=0.05) as client:
        job = client.submit(scan, TINY_JOB)
    assert len(lossy.posts) == 3 and len(set(lossy.posts)) == 1  # three tries, one key
    with api.client() as direct:
        listing = direct.get("/v1/jobs").json()
        assert listing["total"] == before + 1
        assert listing["items"][0]["id"] == job["id"]


def test_client_raises_the_servers_reason_on_a_rejected_upload(api, tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with SelfsampleClient(api.url, "test-key") as client, pytest.raises(ApiError) as err:
        client.submit(bad, {"mode": "sharp"})
    assert err.value.status == 422 and "bad.ply" in err.value.reason


def test_client_does_not_retry_a_4xx(api, tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    with SelfsampleClient(api.url, "wrong-key", backoff=5) as client, pytest.raises(ApiError) as err:
        client.submit(scan, TINY_JOB)  # a retry would sleep 5 s; the test would notice
    assert err.value.status == 401


def test_waiting_polls_at_the_pace_of_the_servers_retry_after(api, tmp_path):
    """No worker runs in this module, so the job stays queued and the API says Retry-After: 5."""
    scan = write_cube(tmp_path / "cube.ply")
    polls: list[float] = []
    with SelfsampleClient(api.url, "test-key") as client:
        job = client.submit(scan, TINY_JOB)
        with pytest.raises(TimeoutError):
            client.wait(job["id"], timeout=6.5, on_update=lambda j: polls.append(time.monotonic()))
    gaps = [b - a for a, b in itertools.pairwise(polls)]
    assert len(polls) == 3, gaps  # at 0, 5 and the deadline; a 2-s poller makes 5
    assert 4.8 <= gaps[0] < 6.0


def test_poll_delay_follows_retry_after_within_a_floor_and_a_ceiling():
    assert poll_delay("5") == 5.0
    assert poll_delay(None) == POLL_DEFAULT
    assert poll_delay("0") == POLL_FLOOR
    assert poll_delay("86400") == POLL_CEILING
    assert poll_delay("soon") == POLL_DEFAULT
    in_ten = formatdate(time.time() + 10, usegmt=True)
    assert 8.0 <= poll_delay(in_ten) <= 10.0
