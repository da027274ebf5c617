"""Completion webhooks from the worker side: real Redis records, a real HTTP receiver on loopback.

The end-to-end path (API, rq worker, the job process) is in
``tests/service/test_webhooks.py``; here each delivery rule is pinned by
calling the sender on real job records.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import threading
import time
import uuid
from collections.abc import Iterator

import pytest
from pydantic import ValidationError
from rq.job import Job

from harness.waiting import wait_until
from harness.webhook_receiver import Listener, Receiver
from selfsample.params import JobParams
from worker import callback_urls, outbox, webhooks
from worker.records import JobRecords, JobState
from worker.settings import Settings, get_settings

SECRET = "worker-side-test-secret"


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver().start()
    yield r
    r.stop()


@pytest.fixture
def listener() -> Iterator[Listener]:
    sock = Listener()
    yield sock
    sock.close()


@pytest.fixture(scope="module")
def records(redis_server) -> JobRecords:
    return JobRecords(redis_server.client(), "webhooktest")


def settings(**overrides) -> Settings:
    values = dict(
        webhook_allowed_hosts="127.0.0.1",
        webhook_allowed_networks="127.0.0.0/8",  # the receiver is on loopback
        webhook_allowed_ports="1024-65535",  # on a free port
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
    # the timeout cut both tries short: waiting out the receiver would take 2 x 1.5 s
    # (the budget is 0.65 s; the bound leaves room for a loaded machine)
    assert time.monotonic() - started < 2 * receiver.delay


def test_a_host_not_allowed_when_the_job_ends_is_never_called(records, receiver):
    job_id = ended_job(records, receiver.url())
    status = webhooks.deliver(records, job_id, settings(webhook_allowed_hosts="station.example"))
    assert status["status"] == "refused" and "'127.0.0.1' is not one this server may call" in status["error"]
    assert status["attempts"] == [] and receiver.received == []
    assert records.get(job_id).webhook["status"] == "refused"


# Any host, public addresses only, on the free ports the test sockets use: what an operator
# who wrote SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS=* gets. Each form below reached 127.0.0.1 or
# 169.254.169.254 before the guard resolved hosts.
ANY_HOST = dict(webhook_allowed_hosts="*", webhook_allowed_networks="", webhook_allowed_ports="1024-65535")
LOOPBACK_FORMS = {
    "ip": "http://127.0.0.1:{port}/hook",
    "decimal": "http://2130706433:{port}/hook",
    "mapped": "http://[::ffff:127.0.0.1]:{port}/hook",
}


def _refused_and_nothing_connected(records, listener: Listener, url: str, **overrides) -> str:
    """Deliver to ``url``; the delivery must be refused before any try, and ``listener`` must
    have seen no connection. Returns the recorded reason."""
    job_id = ended_job(records, url.format(port=listener.port))
    status = webhooks.deliver(records, job_id, settings(**{**ANY_HOST, **overrides}))
    assert status["status"] == "refused" and status["attempts"] == [], status
    assert records.get(job_id).webhook["status"] == "refused"
    assert listener.connections() == 0, "a refused webhook reached the socket"
    return status["error"]


def test_loopback_address_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, LOOPBACK_FORMS["ip"])
    assert "'127.0.0.1' is refused: it leads to a loopback address" in why
    assert "SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS" in why


def test_loopback_written_as_a_decimal_integer_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, LOOPBACK_FORMS["decimal"])
    assert "'2130706433' is refused: it leads to a loopback address" in why


def test_ipv4_mapped_loopback_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, LOOPBACK_FORMS["mapped"])
    assert "'::ffff:127.0.0.1' is refused: it leads to a loopback address" in why


def test_a_name_resolving_to_loopback_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(records, listener, "http://localhost:{port}/hook")
    assert "'localhost' is refused: it leads to a loopback address" in why


def test_a_port_not_allowed_is_refused_and_nothing_connects(records, listener):
    why = _refused_and_nothing_connected(
        records, listener, LOOPBACK_FORMS["ip"], webhook_allowed_networks="127.0.0.0/8", webhook_allowed_ports="80,443"
    )
    assert f"port {listener.port} is not one this server calls back (allowed: 80, 443;" in why


def test_cloud_metadata_address_is_refused_before_any_connection_is_tried(records):
    job_id = ended_job(records, "http://169.254.169.254/latest/meta-data/iam/security-credentials/")
    started = time.monotonic()
    status = webhooks.deliver(records, job_id, settings(**{**ANY_HOST, "webhook_allowed_ports": "80"}))
    assert status["status"] == "refused" and status["attempts"] == [], "refused before any try"
    assert "'169.254.169.254' is refused: it leads to a link-local address" in status["error"]
    assert time.monotonic() - started < 0.5, "no connection was waited for"


@pytest.mark.parametrize("form", sorted(LOOPBACK_FORMS))
def test_the_refused_forms_do_reach_the_socket_once_the_operator_allows_loopback(records, listener, form):
    """The control for the tests above: each form really points at the listening socket."""
    job_id = ended_job(records, LOOPBACK_FORMS[form].format(port=listener.port))
    allowed = settings(
        **{**ANY_HOST, "webhook_allowed_networks": "127.0.0.0/8"}, webhook_attempts=1, webhook_timeout=0.3
    )
    status = webhooks.deliver(records, job_id, allowed)
    assert status["status"] == "failed" and "no answer within" in status["attempts"][0]["error"]
    assert listener.connections() == 1


@pytest.mark.parametrize(
    ("address", "kind"),
    [
        ("10.1.2.3", "private"),
        ("100.64.0.1", "non-public"),
        ("0.0.0.0", "unspecified"),
        ("224.0.0.1", "multicast"),
        ("::1", "loopback"),
        ("fe80::1", "link-local"),
        ("::ffff:10.0.0.1", "private"),
        ("2002:a9fe:a9fe::1", "link-local address through"),  # 6to4 of 169.254.169.254
        ("64:ff9b::7f00:1", "loopback address through"),  # NAT64 of 127.0.0.1
        ("2001:0:4136:e378:8000:63bf:3fff:fdd2", "private"),  # Teredo
        ("8.8.8.8", None),
        ("::ffff:8.8.8.8", None),
        ("2002:808:808::1", None),  # 6to4 of a public address
        ("64:ff9b::808:808", None),  # NAT64 of a public address
        ("2606:4700::1111", None),
    ],
)
def test_addresses_are_judged_by_where_they_lead(address, kind):
    why = callback_urls.address_refusal(ipaddress.ip_address(address), [])
    assert (why is None) if kind is None else (kind in why), why


def test_allowed_networks_let_a_lan_station_through():
    lan = [ipaddress.ip_network("10.20.0.0/16")]
    assert callback_urls.address_refusal(ipaddress.ip_address("10.20.3.4"), lan) is None
    assert callback_urls.address_refusal(ipaddress.ip_address("::ffff:10.20.3.4"), lan) is None
    assert "private" in callback_urls.address_refusal(ipaddress.ip_address("10.21.0.1"), lan)
    assert (
        settings(webhook_allowed_networks="10.20.0.0/16, fd00::/8").to_env()["SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS"]
        == "10.20.0.0/16,fd00::/8"
    )
    with pytest.raises(ValidationError, match="WEBHOOK_ALLOWED_PORTS|webhook_allowed_ports|not a port"):
        settings(webhook_allowed_ports="80,99999")


def test_the_recorded_error_never_holds_the_receivers_text_or_location(records, receiver):
    receiver.body = b"internal stack trace: db password hunter2"
    receiver.location = "/internal/admin?token=s3cr3t"
    receiver.answers = [500, 302]
    moved = ended_job(records, receiver.url())
    webhooks.deliver(records, moved, settings())
    receiver.answers = [403]
    forbidden = ended_job(records, receiver.url())
    webhooks.deliver(records, forbidden, settings())
    seen = [records.get(moved).webhook, records.get(forbidden).webhook]
    assert [[a["status_code"] for a in w["attempts"]] for w in seen] == [[500, 302], [403]]
    text = json.dumps(seen)
    for leak in ("hunter2", "stack trace", "/internal", "token", "s3cr3t", "elsewhere"):
        assert leak not in text, f"{leak!r} from the receiver's answer reached the job's record"
    assert "HTTP 302, a redirect: not followed" in seen[0]["attempts"][1]["error"]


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


@pytest.fixture
def outbox_records(redis_server) -> JobRecords:
    """Records under a prefix of their own: drain() must see only this test's outbox."""
    return JobRecords(redis_server.client(), f"outbox{uuid.uuid4().hex[:8]}")


def _outbox_entry(records: JobRecords, job_id: str) -> tuple[float | None, bool]:
    return records.conn.zscore(webhooks.outbox_key(records), job_id), bool(
        records.conn.exists(webhooks.delivery_key(records, job_id))
    )


def test_a_notice_enqueued_by_a_process_that_died_is_sent_by_any_drainer(outbox_records, receiver):
    job_id = ended_job(outbox_records, receiver.url(), result=RESULT)
    status = webhooks.enqueue(outbox_records, job_id, settings())  # ...and the enqueuing process dies here
    assert status["status"] == "delivering" and receiver.received == []
    assert webhooks.enqueue(outbox_records, job_id, settings()) is None, "enqueued once"
    assert webhooks.drain(outbox_records, settings()) >= 1
    (got,) = receiver.posts()
    assert got.headers["X-Selfsample-Delivery"] == status["delivery_id"] == json.loads(got.body)["delivery_id"]
    assert outbox_records.get(job_id).webhook["status"] == "delivered"
    assert _outbox_entry(outbox_records, job_id) == (None, False), "a delivered notice leaves the outbox"


def test_a_retry_waits_in_the_outbox_for_its_back_off_with_the_same_body(outbox_records, receiver):
    receiver.answers = [503]
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, settings(webhook_backoff=0.5))
    claim = webhooks.take(outbox_records, job_id, settings())
    assert webhooks.try_once(outbox_records, claim, settings(webhook_backoff=0.5)) == 0.5
    assert outbox_records.get(job_id).webhook["status"] == "retrying"
    due, kept = _outbox_entry(outbox_records, job_id)
    assert kept and due > time.time() + 0.3 and webhooks.take(outbox_records, job_id, settings()) is None, "not due yet"
    wait_until(lambda: webhooks.drain(outbox_records, settings()) > 0, 5, interval=0.05, what="the retry")
    first, second = receiver.posts()
    assert (
        first.body == second.body and first.headers["X-Selfsample-Delivery"] == second.headers["X-Selfsample-Delivery"]
    )
    assert [a["status_code"] for a in outbox_records.get(job_id).webhook["attempts"]] == [503, 200]


def test_a_try_whose_claimer_died_is_taken_over_once_its_lease_ends(outbox_records, receiver):
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, settings())
    stale = webhooks.take(outbox_records, job_id, settings())  # this claimer is killed mid-try
    assert stale is not None and webhooks.take(outbox_records, job_id, settings()) is None, "leased"
    assert webhooks.drain(outbox_records, settings()) == 0, "a leased try is nobody else's"
    due, _ = _outbox_entry(outbox_records, job_id)
    assert due >= time.time() + webhooks.lease_seconds(settings()) - 1
    outbox_records.conn.zadd(webhooks.outbox_key(outbox_records), {job_id: time.time()})  # the lease ends
    assert webhooks.drain(outbox_records, settings()) == 1
    assert outbox_records.get(job_id).webhook["status"] == "delivered" and len(receiver.posts()) == 1
    assert not outbox._settle(outbox_records, stale, None), "the dead claimer's token no longer settles anything"


def test_a_job_deleted_while_its_notice_waits_is_not_announced(outbox_records, receiver):
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, settings())
    outbox_records.delete(job_id)
    assert webhooks.drain(outbox_records, settings()) == 1
    assert receiver.received == [] and _outbox_entry(outbox_records, job_id) == (None, False)


def test_a_drainer_thread_sends_what_is_due_and_stops_when_told(outbox_records, receiver):
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, settings())
    thread, stop = webhooks.start_drainer(outbox_records, settings())
    try:
        wait_until(lambda: len(receiver.posts()) == 1, 5, what="the drainer's try")
    finally:
        stop.set()
        thread.join(webhooks.DRAIN_INTERVAL + 5)
    assert not thread.is_alive() and outbox_records.get(job_id).webhook["status"] == "delivered"
