"""Completion webhooks end to end: real API, real Redis, a real ``rq worker``, a real receiver.

Tests run in file order: the first one needs the queue without a worker.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator

import pytest
from redis import Redis

from harness import REPO
from harness.api import serve_app, stop_app
from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import cube_points, write_cube
from harness.waiting import wait_until
from harness.webhook_jobs import TO_LOOPBACK
from harness.webhook_receiver import Listener, Receiver
from harness.workers import WorkerFactory
from selfsample.io import write_scan
from service.cli import main as selfsample_main

SECRET = "deployment-webhook-secret-1"


@pytest.fixture(scope="module")
def service_settings(redis_server, tmp_path_factory):
    return fast_settings(
        tmp_path_factory.mktemp("service"),
        redis_server.url,
        **TO_LOOPBACK,
        webhook_secret=SECRET,
        webhook_attempts=3,
        webhook_timeout=3,
        webhook_backoff=0.3,
    )


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> bytes:
    return write_cube(tmp_path_factory.mktemp("scan") / "cube.ply").read_bytes()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver().start()
    yield r
    r.stop()


@pytest.fixture(scope="module")
def verify():
    """The station-side check exactly as docs/webhooks.md prints it."""
    text = (REPO / "docs" / "webhooks.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    namespace: dict = {}
    exec(code, namespace)
    return namespace["verify_selfsample_webhook"]


def _submit(c, scan: bytes, data: dict) -> dict:
    r = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=data)
    assert r.status_code == 202, r.text
    return r.json()


def _delivered(c, job_id: str, timeout: float = 30) -> dict:
    def done():
        job = c.get(f"/v1/jobs/{job_id}").json()
        return job if (job.get("webhook") or {}).get("status") in ("delivered", "failed", "refused") else None

    return wait_until(done, timeout, interval=0.2, what=f"the webhook of job {job_id}")


def test_job_canceled_while_queued_is_announced_by_the_api(api, scan, receiver):
    with api.client() as c:
        job = _submit(c, scan, {**TINY_JOB, "callback_url": receiver.url()})
        assert c.post(f"/v1/jobs/{job['id']}/cancel").json()["state"] == "canceled"
        done = _delivered(c, job["id"])
    assert done["state"] == "canceled" and done["webhook"]["status"] == "delivered"
    (notice,) = receiver.posts()
    body = json.loads(notice.body)
    assert body["state"] == "canceled" and body["job_id"] == job["id"] and body["result_url"] is None


def test_callback_host_not_allowed_is_refused_at_submission_with_the_reason(api, scan, tmp_path, capsys):
    with api.client() as c:
        total = c.get("/v1/jobs").json()["total"]
        r = c.post(
            "/v1/jobs",
            files={"file": ("cube.ply", scan)},
            data={**TINY_JOB, "callback_url": "http://169.254.169.254/latest/meta-data"},
        )
        assert r.status_code == 422
        (error,) = r.json()["errors"]
        assert error["loc"] == ["body", "callback_url"] and "'169.254.169.254' is not one" in error["msg"]
        assert error["field"] == "callback_url" and error["msg"] in r.json()["detail"]
        ftp = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data={**TINY_JOB, "callback_url": "ftp://x/"})
        assert ftp.status_code == 422 and ftp.json()["errors"][0]["loc"] == ["body", "callback_url"]
        cube = tmp_path / "cube.ply"
        cube.write_bytes(scan)
        code = selfsample_main(
            [
                "submit",
                str(cube),
                "--server",
                api.url,
                "--api-key",
                "test-key",
                "--callback-url",
                "http://station.elsewhere.example/hook",
            ]
        )
        assert code == 2
        assert "HTTP 422" in capsys.readouterr().err
        assert c.get("/v1/jobs").json()["total"] == total, "no job was created"


def test_callback_url_leading_inside_is_refused_at_submission_with_the_reason(redis_server, scan, tmp_path):
    """An API whose operator allows any host still refuses, at submission, every URL that
    leads to a non-public address or a port not allowed; the socket behind them hears nothing."""
    listener = Listener()
    strict = serve_app(
        fast_settings(
            tmp_path,
            redis_server.url,
            redis_prefix="strictwebhooks",
            webhook_allowed_hosts="*",
            webhook_allowed_ports="80,443,1024-65535",
            webhook_secret=SECRET,
        )
    )
    port = listener.port
    refused = {
        f"http://127.0.0.1:{port}/hook": "'127.0.0.1' is refused: it leads to a loopback address",
        f"http://2130706433:{port}/hook": "'2130706433' is refused: it leads to a loopback address",
        f"http://[::ffff:127.0.0.1]:{port}/hook": "'::ffff:127.0.0.1' is refused: it leads to a loopback",
        f"http://localhost:{port}/hook": "'localhost' is refused: it leads to a loopback address",
        "http://169.254.169.254/latest/meta-data": "'169.254.169.254' is refused: it leads to a link-local",
        "http://example.com:22/hook": "port 22 is not one this server calls back",
    }
    try:
        with strict.client() as c:
            for url, reason in refused.items():
                r = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data={**TINY_JOB, "callback_url": url})
                assert r.status_code == 422, (url, r.text)
                assert r.headers["content-type"].startswith("application/problem+json")
                (error,) = r.json()["errors"]
                assert error["loc"] == ["body", "callback_url"] and reason in error["msg"], (url, error)
            assert c.get("/v1/jobs").json()["total"] == 0, "no job was created"
        assert listener.connections() == 0
    finally:
        stop_app(strict)
        listener.close()


def test_submit_with_callback_url_gets_a_notice_the_documented_check_verifies(
    api, workers, scan, receiver, verify, tmp_path, capsys
):
    workers.start()
    cube = tmp_path / "cube.ply"
    cube.write_bytes(scan)
    options = [f"--{k.replace('_', '-')}={v}" for k, v in TINY_JOB.items()]
    code = selfsample_main(
        [
            "submit",
            str(cube),
            "--server",
            api.url,
            "--api-key",
            "test-key",
            "--wait",
            "-q",
            "--callback-url",
            receiver.url(),
            *options,
        ]
    )
    assert code == 0
    job_id = capsys.readouterr().out.split()[0]
    with api.client() as c:
        job = _delivered(c, job_id)
        (notice,) = receiver.posts()
        assert verify(SECRET.encode(), notice.headers, notice.body)
        assert not verify(SECRET.encode(), notice.headers, notice.body.replace(b"succeeded", b"failed"))
        assert not verify(b"not-the-deployment-secret", notice.headers, notice.body)
        assert not verify(SECRET.encode(), notice.headers, notice.body, now=time.time() + 3600), "a replay"
        body = json.loads(notice.body)
        assert body["state"] == "succeeded" and body["job_id"] == job_id and body["summary"]["points"] == 3000
        assert c.get(body["result_url"]).status_code == 200
    assert job["params"]["callback_url"] == receiver.url()
    assert job["webhook"]["status"] == "delivered"
    assert [a["status_code"] for a in job["webhook"]["attempts"]] == [200]


def test_receiver_answering_500_is_retried_and_the_job_still_succeeds(api, workers, scan, receiver):
    receiver.answers = [500, 500]
    with api.client() as c:
        job = _submit(c, scan, {**TINY_JOB, "callback_url": receiver.url()})
        done = _delivered(c, job["id"], timeout=120)
    assert done["state"] == "succeeded" and done["result"]["points"] == 3000
    assert done["webhook"]["status"] == "delivered"
    assert [a["status_code"] for a in done["webhook"]["attempts"]] == [500, 500, 200]
    assert "HTTP 500" in done["webhook"]["attempts"][0]["error"]
    assert len(receiver.posts()) == 3


def test_failed_job_is_announced_with_state_failed(api, workers, receiver, tmp_path):
    few = write_scan(tmp_path / "few.ply", cube_points(120)).read_bytes()
    with api.client() as c:
        job = _submit(c, few, {**TINY_JOB, "points": "200", "k": "200", "callback_url": receiver.url()})
        done = _delivered(c, job["id"], timeout=120)
    assert done["state"] == "failed" and done["webhook"]["status"] == "delivered"
    body = json.loads(receiver.posts()[0].body)
    assert body["state"] == "failed" and body["error"] == done["error"] and "k=200" in body["error"]
    assert body["result_url"] is None


def test_a_worker_killed_during_the_back_off_leaves_the_notice_to_the_next_worker(
    api, workers, service_settings, receiver, verify, tmp_path, tmp_path_factory
):
    """At least once: the receiver answers 503, the worker (parent and job process) is
    kill -9'd while it waits to try again; the notice is sent from the outbox in Redis
    (by the API's drainer or the worker started afterwards), with the same body and
    delivery id, and only once."""
    workers.stop_all()  # the module's worker waits 0.3 s between tries: too short to kill in
    slow = WorkerFactory(
        service_settings.model_copy(update={"webhook_backoff": 4.0}), tmp_path_factory.mktemp("slow-workers")
    )
    receiver.answers = [503]
    few = write_scan(tmp_path / "few.ply", cube_points(120)).read_bytes()  # fails at once: a cheap job
    try:
        first = slow.start()
        with api.client() as c:
            job = _submit(c, few, {**TINY_JOB, "points": "200", "k": "200", "callback_url": receiver.url()})
            wait_until(lambda: len(receiver.posts()) == 1, 60, what="the first try")
            wait_until(
                lambda: (c.get(f"/v1/jobs/{job['id']}").json()["webhook"] or {}).get("status") == "retrying",
                5,
                what="the first try's record",
            )
            first.kill9()  # the notice now lives only in the outbox, which the API and any worker drain
            slow.start()
            done = _delivered(c, job["id"], timeout=60)
            time.sleep(2 * 1.0 + 0.5)  # two more drain turns: nothing else is sent
    finally:
        slow.stop_all()
    assert done["state"] == "failed" and done["webhook"]["status"] == "delivered"
    assert [a["status_code"] for a in done["webhook"]["attempts"]] == [503, 200]
    tries = receiver.posts()
    assert len(tries) == 2, "exactly one notice answered 2xx, after the one answered 503"
    assert tries[0].body == tries[1].body and json.loads(tries[1].body)["state"] == "failed"
    ids = {t.headers["X-Selfsample-Delivery"] for t in tries}
    assert ids == {json.loads(tries[0].body)["delivery_id"]} == {done["webhook"]["delivery_id"]}
    assert all(verify(SECRET.encode(), t.headers, t.body) for t in tries), "every try is signed"
    outbox = Redis.from_url(service_settings.redis_url)
    assert not outbox.exists(f"{service_settings.redis_prefix}:webhook:{job['id']}"), "nothing left in the outbox"
    assert not outbox.zscore(f"{service_settings.redis_prefix}:webhooks:due", job["id"])
