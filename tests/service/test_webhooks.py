"""Completion webhooks end to end: real API, real Redis, a real ``rq worker``, a real receiver.

Tests run in file order: the first one needs the queue without a worker.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator

import pytest

from selfsample.io import write_scan
from service.cli import main as selfsample_main
from tests.support import REPO
from tests.support.jobs import TINY_JOB
from tests.support.settings import fast_settings
from tests.support.shapes import cube_points, write_cube
from tests.support.waiting import wait_until
from tests.support.webhook_receiver import Receiver

SECRET = "deployment-webhook-secret-1"


@pytest.fixture(scope="module")
def service_settings(redis_server, tmp_path_factory):
    return fast_settings(
        tmp_path_factory.mktemp("service"),
        redis_server.url,
        webhook_allowed_hosts="127.0.0.1",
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
