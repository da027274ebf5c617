"""Completion webhooks from the worker side: real Redis records, a real HTTP receiver on loopback.

The end-to-end path (API, rq worker, the job process) is in
``tests/service/test_webhooks.py``; here each delivery rule is pinned by
calling the sender on real job records. Which URLs may be called is
``test_callback_urls.py``; the outbox that makes delivery survive a dead
process is ``test_outbox.py``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import threading
import time

import pytest
from pydantic import ValidationError
from rq.job import Job

from harness.waiting import wait_until
from harness.webhook_jobs import RESULT, SECRET, ended_job, webhook_settings
from worker import callback_urls, webhooks
from worker.records import JobRecords, JobState
from worker.settings import Settings, get_settings


@pytest.fixture(scope="module")
def records(redis_server) -> JobRecords:
    return JobRecords(redis_server.client(), "webhooktest")


def test_notice_is_signed_over_the_timestamp_and_the_exact_body(records, receiver):
    job_id = ended_job(records, receiver.url(), result=RESULT)
    status = webhooks.deliver(records, job_id, webhook_settings())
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
    webhooks.deliver(records, job_id, webhook_settings(webhook_backoff=0.2))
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
    status = webhooks.deliver(records, job_id, webhook_settings())
    record = records.get(job_id)
    assert status["status"] == record.webhook["status"] == "failed"
    assert len(record.webhook["attempts"]) == 3 and len(receiver.posts()) == 3
    assert record.state == JobState.failed and record.error == "k=100 needs more points"
    assert json.loads(receiver.posts()[0].body)["error"] == "k=100 needs more points"


def test_a_refusal_is_final_and_a_redirect_is_never_followed(records, receiver):
    receiver.answers = [401]
    refused = webhooks.deliver(records, ended_job(records, receiver.url()), webhook_settings())
    assert refused["status"] == "failed" and len(refused["attempts"]) == 1
    assert "HTTP 401" in refused["attempts"][0]["error"]
    receiver.answers = [307]
    moved = webhooks.deliver(records, ended_job(records, receiver.url()), webhook_settings())
    assert moved["status"] == "failed" and len(moved["attempts"]) == 1
    assert "not followed" in moved["attempts"][0]["error"]
    assert not receiver.posts("/elsewhere") and len(receiver.received) == 2


def test_an_unanswering_receiver_times_out_and_is_retried(records, receiver):
    receiver.delay = 1.5
    job_id = ended_job(records, receiver.url())
    started = time.monotonic()
    status = webhooks.deliver(records, job_id, webhook_settings(webhook_attempts=2, webhook_timeout=0.3))
    assert status["status"] == "failed" and len(status["attempts"]) == 2
    assert all("no answer within" in a["error"] for a in status["attempts"]), status
    # the timeout cut both tries short: waiting out the receiver would take 2 x 1.5 s
    # (the budget is 0.65 s; the bound leaves room for a loaded machine)
    assert time.monotonic() - started < 2 * receiver.delay


def test_a_host_not_allowed_when_the_job_ends_is_never_called(records, receiver):
    job_id = ended_job(records, receiver.url())
    status = webhooks.deliver(records, job_id, webhook_settings(webhook_allowed_hosts="station.example"))
    assert status["status"] == "refused" and "'127.0.0.1' is not one this server may call" in status["error"]
    assert status["attempts"] == [] and receiver.received == []
    assert records.get(job_id).webhook["status"] == "refused"


def test_the_recorded_error_never_holds_the_receivers_text_or_location(records, receiver):
    receiver.body = b"internal stack trace: db password hunter2"
    receiver.location = "/internal/admin?token=s3cr3t"
    receiver.answers = [500, 302]
    moved = ended_job(records, receiver.url())
    webhooks.deliver(records, moved, webhook_settings())
    receiver.answers = [403]
    forbidden = ended_job(records, receiver.url())
    webhooks.deliver(records, forbidden, webhook_settings())
    seen = [records.get(moved).webhook, records.get(forbidden).webhook]
    assert [[a["status_code"] for a in w["attempts"]] for w in seen] == [[500, 302], [403]]
    text = json.dumps(seen)
    for leak in ("hunter2", "stack trace", "/internal", "token", "s3cr3t", "elsewhere"):
        assert leak not in text, f"{leak!r} from the receiver's answer reached the job's record"
    assert "HTTP 302, a redirect: not followed" in seen[0]["attempts"][1]["error"]


def test_each_job_is_announced_once_however_many_paths_notify(records, receiver):
    job_id = ended_job(records, receiver.url(), state=JobState.canceled)
    threads = [webhooks.notify(records, job_id, webhook_settings()) for _ in range(5)]
    for t in threads:
        t.join(10)
    assert webhooks.deliver(records, job_id, webhook_settings()) is None
    assert len(receiver.posts()) == 1 and json.loads(receiver.posts()[0].body)["state"] == "canceled"


def test_unfinished_jobs_and_jobs_without_callback_url_send_nothing(records, receiver):
    running = ended_job(records, receiver.url(), state=JobState.queued)
    assert webhooks.deliver(records, running, webhook_settings()) is None
    assert records.get(running).webhook is None
    silent = ended_job(records, None)
    assert webhooks.deliver(records, silent, webhook_settings()) is None
    assert receiver.received == []


def test_a_job_whose_worker_is_lost_for_good_is_announced_as_failed(redis_server, receiver, monkeypatch):
    from worker.callbacks import record_worker_loss

    for name, value in webhook_settings(redis_url=redis_server.url, redis_prefix="webhooklost").to_env().items():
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
    assert callback_urls.host_allowed("station-7.lab", allowed)
    assert callback_urls.host_allowed("STATION-7.LAB.", allowed)
    assert callback_urls.host_allowed("a.b.scan.example", allowed)
    assert not callback_urls.host_allowed("scan.example", allowed)
    assert not callback_urls.host_allowed("evilscan.example", allowed)
    assert not callback_urls.host_allowed("station-7.lab.evil.example", allowed)
    assert callback_urls.host_allowed("10.0.0.5", allowed) and not callback_urls.host_allowed("10.0.0.50", allowed)
    assert callback_urls.host_allowed("::1", allowed)
    assert callback_urls.host_allowed("anything", ["*"]) and not callback_urls.host_allowed("anything", [])


def test_webhooks_are_off_by_default_and_allowed_hosts_need_a_secret():
    assert "sends no webhooks" in callback_urls.refusal("http://127.0.0.1/hook", Settings())
    with pytest.raises(ValidationError, match="SELFSAMPLE_WEBHOOK_SECRET"):
        Settings(webhook_allowed_hosts="127.0.0.1")
    with pytest.raises(ValidationError, match="at least 16"):
        Settings(webhook_allowed_hosts="127.0.0.1", webhook_secret="short")
    s = webhook_settings()
    assert SECRET not in repr(s) and s.to_env()["SELFSAMPLE_WEBHOOK_SECRET"] == SECRET
    assert s.to_env()["SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS"] == "127.0.0.1"
    assert Settings().webhook_budget() == 4 * 5 + 1 + 2 + 4


def test_delivery_threads_can_be_waited_for_within_a_bound(records, receiver):
    receiver.delay = 0.5
    job_id = ended_job(records, receiver.url())
    thread = webhooks.notify(records, job_id, webhook_settings())
    started = time.monotonic()
    webhooks.wait_for_deliveries(0.1)
    assert time.monotonic() - started < 0.4 and thread.is_alive(), "the wait is bounded"
    webhooks.wait_for_deliveries(10)
    assert not thread.is_alive() and records.get(job_id).webhook["status"] == "delivered"
    assert not any(t.name.startswith("webhook-") for t in threading.enumerate())
