"""Completion webhooks from the worker side: real Redis records, a real HTTP receiver on loopback.

The end-to-end path (API, rq worker, the job process) is in
``tests/service/test_webhooks.py``; here each delivery rule is pinned by
calling the sender on real job records.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
import time
import uuid
from collections.abc import Iterator

import pytest
from pydantic import ValidationError
from rq.job import Job

from selfsample.params import JobParams
from tests.support.waiting import wait_until
from tests.support.webhook_receiver import Receiver
from worker import webhooks
from worker.records import JobRecords, JobState
from worker.settings import Settings, get_settings

SECRET = "worker-side-test-secret"


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver().start()
    yield r
    r.stop()


@pytest.fixture(scope="module")
def records(redis_server) -> JobRecords:
    return JobRecords(redis_server.client(), "webhooktest")


def settings(**overrides) -> Settings:
    values = dict(
        webhook_allowed_hosts="127.0.0.1",
        webhook_secret=SECRET,
        webhook_attempts=3,
        webhook_timeout=1.0,
        webhook_backoff=0.05,
    )
    return Settings(**{**values, **overrides})


def ended_job(records: JobRecords, url: str | None, state: JobState = JobState.succeeded, **fields) -> str:
    job_id = uuid.uuid4().hex
    params = JobParams(callback_url=url, label="scan 42").model_dump(mode="json")
    records.create(job_id, params=params, input={"points": 2000}, label="scan 42")
    if state != JobState.queued:
        records.transition(job_id, state, allowed_from={JobState.queued}, message="done", **fields)
    return job_id


RESULT = {
    "points": 3000,
    "input_points": 2000,
    "iterations": 12,
    "stop_reason": "max_iterations",
    "files": {"result.ply": {"key": "jobs/x/result.ply", "bytes": 4096}},
}


def test_notice_is_signed_over_the_timestamp_and_the_exact_body(records, receiver):
    job_id = ended_job(records, receiver.url(), result=RESULT)
    status = webhooks.deliver(records, job_id, settings())
    assert status["status"] == "delivered"
    (got,) = receiver.posts()
    timestamp = got.headers["X-Selfsample-Timestamp"]
    assert abs(time.time() - int(timestamp)) < 60
    expected = hmac.new(SECRET.encode(), timestamp.encode() + b"." + got.body, hashlib.sha256).hexdigest()
    assert got.headers["X-Selfsample-Signature"] == f"sha256={expected}"
    assert got.headers["Content-Type"] == "application/json"
    body = json.loads(got.body)
    assert body["job_id"] == job_id and body["state"] == "succeeded" and body["event"] == "job.finished"
    assert body["result_url"] == f"/v1/jobs/{job_id}/result?format=ply" and body["error"] is None
    assert body["summary"]["points"] == 3000 and body["summary"]["files"] == {"result.ply": 4096}
    assert "key" not in json.dumps(body["summary"]), "storage keys stay internal"
    assert got.headers["X-Selfsample-Delivery"] == body["delivery_id"] == status["delivery_id"]
    forged = hmac.new(b"another-secret", timestamp.encode() + b"." + got.body, hashlib.sha256).hexdigest()
    assert got.headers["X-Selfsample-Signature"] != f"sha256={forged}"


def test_failing_receiver_is_retried_with_backoff_and_every_try_is_recorded(records, receiver):
    receiver.answers = [500, 503]
    job_id = ended_job(records, receiver.url(), result=RESULT)
    webhooks.deliver(records, job_id, settings(webhook_backoff=0.2))
    record = records.get(job_id)
    assert record.state == JobState.succeeded
    assert record.webhook["status"] == "delivered"
    assert [a["status_code"] for a in record.webhook["attempts"]] == [500, 503, 200]
    assert "HTTP 500" in record.webhook["attempts"][0]["error"] and record.webhook["attempts"][2]["error"] is None
    posts = receiver.posts()
    assert posts[1].at - posts[0].at >= 0.2 and posts[2].at - posts[1].at >= 0.4, "the waits double"
    assert len({p.body for p in posts}) == 1, "every try sends the same body"


def test_delivery_gives_up_after_its_tries_and_the_job_keeps_its_state(records, receiver):
    receiver.answers = [500] * 10
    job_id = ended_job(records, receiver.url(), state=JobState.failed, error="k=100 needs more points")
    status = webhooks.deliver(records, job_id, settings())
    record = records.get(job_id)
    assert status["status"] == record.webhook["status"] == "failed"
    assert len(record.webhook["attempts"]) == 3 and len(receiver.posts()) == 3
    assert record.state == JobState.failed and record.error == "k=100 needs more points"
    assert json.loads(receiver.posts()[0].body)["error"] == "k=100 needs more points"


def test_a_refusal_is_final_and_a_redirect_is_never_followed(records, receiver):
    receiver.answers = [401]
    refused = webhooks.deliver(records, ended_job(records, receiver.url()), settings())
    assert refused["status"] == "failed" and len(refused["attempts"]) == 1
    assert "HTTP 401" in refused["attempts"][0]["error"]
    receiver.answers = [307]
    moved = webhooks.deliver(records, ended_job(records, receiver.url()), settings())
    assert moved["status"] == "failed" and len(moved["attempts"]) == 1
    assert "not followed" in moved["attempts"][0]["error"]
    assert not receiver.posts("/elsewhere") and len(receiver.received) == 2


def test_an_unanswering_receiver_times_out_and_is_retried(records, receiver):
    receiver.delay = 1.5
    job_id = ended_job(records, receiver.url())
    started = time.monotonic()
    status = webhooks.deliver(records, job_id, settings(webhook_attempts=2, webhook_timeout=0.3))
    assert status["status"] == "failed" and len(status["attempts"]) == 2
    assert all("no answer within" in a["error"] for a in status["attempts"]), status
    assert time.monotonic() - started < settings(webhook_attempts=2, webhook_timeout=0.3).webhook_budget() + 1


def test_a_host_not_allowed_when_the_job_ends_is_never_called(records, receiver):
    job_id = ended_job(records, receiver.url())
    status = webhooks.deliver(records, job_id, settings(webhook_allowed_hosts="station.example"))
    assert status["status"] == "refused" and "'127.0.0.1' is not one this server may call" in status["error"]
    assert status["attempts"] == [] and receiver.received == []
    assert records.get(job_id).webhook["status"] == "refused"


def test_each_job_is_announced_once_however_many_paths_notify(records, receiver):
    job_id = ended_job(records, receiver.url(), state=JobState.canceled)
    threads = [webhooks.notify(records, job_id, settings()) for _ in range(5)]
    for t in threads:
        t.join(10)
    assert webhooks.deliver(records, job_id, settings()) is None
    assert len(receiver.posts()) == 1 and json.loads(receiver.posts()[0].body)["state"] == "canceled"


def test_unfinished_jobs_and_jobs_without_callback_url_send_nothing(records, receiver):
    running = ended_job(records, receiver.url(), state=JobState.queued)
    assert webhooks.deliver(records, running, settings()) is None
    assert records.get(running).webhook is None
    silent = ended_job(records, None)
    assert webhooks.deliver(records, silent, settings()) is None
    assert receiver.received == []


def test_a_job_whose_worker_is_lost_for_good_is_announced_as_failed(redis_server, receiver, monkeypatch):
    from worker.callbacks import record_worker_loss

    for name, value in settings(redis_url=redis_server.url, redis_prefix="webhooklost").to_env().items():
        monkeypatch.setenv(name, value)
    get_settings.cache_clear()
    try:
        conn = redis_server.client()
        lost = JobRecords(conn, "webhooklost")
        job_id = ended_job(lost, receiver.url(), state=JobState.training)
        job = Job.create("worker.job.run_job", args=(job_id,), id=job_id, connection=conn)  # no retries left
        record_worker_loss(conn, job, "the process training this job was killed")
        wait_until(
            lambda: (lost.get(job_id).webhook or {}).get("status") == "delivered",
            10,
            what="the delivery from the worker-loss path",
        )
    finally:
        get_settings.cache_clear()
    body = json.loads(receiver.posts()[0].body)
    assert body["state"] == "failed" and "was killed" in body["error"]


def test_allowed_hosts_match_names_subdomains_and_ip_literals_only():
    allowed = ["station-7.lab", "*.scan.example", "10.0.0.5", "[::1]"]
    assert webhooks.host_allowed("station-7.lab", allowed)
    assert webhooks.host_allowed("STATION-7.LAB.", allowed)
    assert webhooks.host_allowed("a.b.scan.example", allowed)
    assert not webhooks.host_allowed("scan.example", allowed)
    assert not webhooks.host_allowed("evilscan.example", allowed)
    assert not webhooks.host_allowed("station-7.lab.evil.example", allowed)
    assert webhooks.host_allowed("10.0.0.5", allowed) and not webhooks.host_allowed("10.0.0.50", allowed)
    assert webhooks.host_allowed("::1", allowed)
    assert webhooks.host_allowed("anything", ["*"]) and not webhooks.host_allowed("anything", [])


def test_webhooks_are_off_by_default_and_allowed_hosts_need_a_secret():
    assert "sends no webhooks" in webhooks.refusal("http://127.0.0.1/hook", Settings())
    with pytest.raises(ValidationError, match="SELFSAMPLE_WEBHOOK_SECRET"):
        Settings(webhook_allowed_hosts="127.0.0.1")
    with pytest.raises(ValidationError, match="at least 16"):
        Settings(webhook_allowed_hosts="127.0.0.1", webhook_secret="short")
    s = settings()
    assert SECRET not in repr(s) and s.to_env()["SELFSAMPLE_WEBHOOK_SECRET"] == SECRET
    assert s.to_env()["SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS"] == "127.0.0.1"
    assert Settings().webhook_budget() == 4 * 5 + 1 + 2 + 4


def test_delivery_threads_can_be_waited_for_within_a_bound(records, receiver):
    receiver.delay = 0.5
    job_id = ended_job(records, receiver.url())
    thread = webhooks.notify(records, job_id, settings())
    started = time.monotonic()
    webhooks.wait_for_deliveries(0.1)
    assert time.monotonic() - started < 0.4 and thread.is_alive(), "the wait is bounded"
    webhooks.wait_for_deliveries(10)
    assert not thread.is_alive() and records.get(job_id).webhook["status"] == "delivered"
    assert not any(t.name.startswith("webhook-") for t in threading.enumerate())
