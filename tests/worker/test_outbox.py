"""The webhook outbox (worker/outbox.py): pending notices kept in Redis, so a notice whose
process died is still delivered once, by any drainer."""

from __future__ import annotations

import json
import time
import uuid

import pytest

from harness.waiting import wait_until
from harness.webhook_jobs import RESULT, ended_job, webhook_settings
from worker import outbox, webhooks
from worker.records import JobRecords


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
    status = webhooks.enqueue(outbox_records, job_id, webhook_settings())  # ...and the enqueuing process dies here
    assert status["status"] == "delivering" and receiver.received == []
    assert webhooks.enqueue(outbox_records, job_id, webhook_settings()) is None, "enqueued once"
    assert webhooks.drain(outbox_records, webhook_settings()) >= 1
    (got,) = receiver.posts()
    assert got.headers["X-Selfsample-Delivery"] == status["delivery_id"] == json.loads(got.body)["delivery_id"]
    assert outbox_records.get(job_id).webhook["status"] == "delivered"
    assert _outbox_entry(outbox_records, job_id) == (None, False), "a delivered notice leaves the outbox"


def test_a_retry_waits_in_the_outbox_for_its_back_off_with_the_same_body(outbox_records, receiver):
    receiver.answers = [503]
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, webhook_settings(webhook_backoff=0.5))
    claim = webhooks.take(outbox_records, job_id, webhook_settings())
    assert webhooks.try_once(outbox_records, claim, webhook_settings(webhook_backoff=0.5)) == 0.5
    assert outbox_records.get(job_id).webhook["status"] == "retrying"
    due, kept = _outbox_entry(outbox_records, job_id)
    assert kept and due > time.time() + 0.3 and webhooks.take(outbox_records, job_id, webhook_settings()) is None, (
        "not due yet"
    )
    wait_until(lambda: webhooks.drain(outbox_records, webhook_settings()) > 0, 5, interval=0.05, what="the retry")
    first, second = receiver.posts()
    assert (
        first.body == second.body and first.headers["X-Selfsample-Delivery"] == second.headers["X-Selfsample-Delivery"]
    )
    assert [a["status_code"] for a in outbox_records.get(job_id).webhook["attempts"]] == [503, 200]


def test_a_try_whose_claimer_died_is_taken_over_once_its_lease_ends(outbox_records, receiver):
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, webhook_settings())
    stale = webhooks.take(outbox_records, job_id, webhook_settings())  # this claimer is killed mid-try
    assert stale is not None and webhooks.take(outbox_records, job_id, webhook_settings()) is None, "leased"
    assert webhooks.drain(outbox_records, webhook_settings()) == 0, "a leased try is nobody else's"
    due, _ = _outbox_entry(outbox_records, job_id)
    assert due >= time.time() + webhooks.lease_seconds(webhook_settings()) - 1
    outbox_records.conn.zadd(webhooks.outbox_key(outbox_records), {job_id: time.time()})  # the lease ends
    assert webhooks.drain(outbox_records, webhook_settings()) == 1
    assert outbox_records.get(job_id).webhook["status"] == "delivered" and len(receiver.posts()) == 1
    assert not outbox._settle(outbox_records, stale, None), "the dead claimer's token no longer settles anything"


def test_a_job_deleted_while_its_notice_waits_is_not_announced(outbox_records, receiver):
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, webhook_settings())
    outbox_records.delete(job_id)
    assert webhooks.drain(outbox_records, webhook_settings()) == 1
    assert receiver.received == [] and _outbox_entry(outbox_records, job_id) == (None, False)


def test_a_drainer_thread_sends_what_is_due_and_stops_when_told(outbox_records, receiver):
    job_id = ended_job(outbox_records, receiver.url())
    webhooks.enqueue(outbox_records, job_id, webhook_settings())
    thread, stop = webhooks.start_drainer(outbox_records, webhook_settings())
    try:
        wait_until(lambda: len(receiver.posts()) == 1, 5, what="the drainer's try")
    finally:
        stop.set()
        thread.join(webhooks.DRAIN_INTERVAL + 5)
    assert not thread.is_alive() and outbox_records.get(job_id).webhook["status"] == "delivered"
