"""The webhook outbox in Redis: pending deliveries, each try claimed with a lease, drained by any process.

A pending delivery lives in Redis, not in a thread: ``<prefix>:webhooks:due``,
a sorted set of job ids scored by when the next try may start
(:func:`outbox_key`), and ``<prefix>:webhook:<job id>``, a hash with the exact
body, the URL, the delivery id, the tries made and, while a try runs, its
claimer's token (:func:`delivery_key`).

* :func:`enqueue` claims the job record's ``webhook`` field and puts the
  delivery in the outbox, due now, in one atomic step (a delivery happens
  once however many paths race).
* :func:`take` claims one due try: its score moves to the end of a lease
  (:func:`lease_seconds`), so a claimer killed mid-try leaves an entry that
  is due again once the lease runs out.
* :func:`try_once` checks the URL again, makes the try
  (:func:`worker.webhook_post.send`), records it on the job and settles the
  entry: gone once delivered, failed or refused, or back with the back-off as
  its score; only the lease's holder may settle it.
* :func:`drain` tries everything due; :func:`start_drainer` runs it in a
  thread (every worker parent has one, and so has the API while webhooks are
  on).

The process where a job ended follows its own delivery at once
(:func:`worker.webhooks.deliver`); the design is told in :mod:`worker.webhooks`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any

from redis.exceptions import RedisError

from worker.callback_urls import Refused, check
from worker.records import JobRecords
from worker.replies import members, text
from worker.settings import Settings
from worker.webhook_post import payload, send

# One logger for the whole feature (worker.webhooks, worker.webhook_post and this module).
log = logging.getLogger("worker.webhooks")

# Set the record's webhook field only if the job exists, is terminal and has
# none yet: the one atomic step that makes a delivery happen once.
# KEYS: the record. ARGV: the field's JSON.
_CLAIM_STEP = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
local state = redis.call('HGET', KEYS[1], 'state')
if state ~= '"succeeded"' and state ~= '"failed"' and state ~= '"canceled"' then return 0 end
local current = redis.call('HGET', KEYS[1], 'webhook')
if current and current ~= 'null' then return 0 end
redis.call('HSET', KEYS[1], 'webhook', ARGV[1])
"""
_CLAIM = _CLAIM_STEP + "return 1\n"


# Enqueue a delivery: set the record's webhook field only if the job exists, is terminal and
# has none yet (the one atomic step that makes a delivery happen once), and in the same step
# put the delivery in the outbox, due now.
# KEYS: the record, the outbox's sorted set, the delivery's hash.
# ARGV: the field's JSON, the job id, now, the body, the URL, the delivery id.
_ENQUEUE = (
    _CLAIM_STEP
    + """redis.call('HSET', KEYS[3], 'body', ARGV[4], 'url', ARGV[5], 'delivery_id', ARGV[6], 'tries', 0)
redis.call('ZADD', KEYS[2], ARGV[3], ARGV[2])
return 1
"""
)

# Claim one due delivery: only if it is in the outbox and due, move its score to the lease's
# end and store the claimer's token. KEYS: the sorted set, the hash. ARGV: job id, now,
# lease end, token. Returns the hash's fields, or false.
_TAKE = """
local due = redis.call('ZSCORE', KEYS[1], ARGV[1])
if not due or tonumber(due) > tonumber(ARGV[2]) then return false end
if redis.call('EXISTS', KEYS[2]) == 0 then redis.call('ZREM', KEYS[1], ARGV[1]) return false end
redis.call('ZADD', KEYS[1], ARGV[3], ARGV[1])
redis.call('HSET', KEYS[2], 'token', ARGV[4])
return redis.call('HGETALL', KEYS[2])
"""

# After a try: only the holder of the lease may settle it. ARGV: job id, token, tries made,
# when the next try is due ('' when the delivery is settled: delivered, failed or refused).
_SETTLE = """
if redis.call('HGET', KEYS[2], 'token') ~= ARGV[2] then return 0 end
if ARGV[4] == '' then
  redis.call('ZREM', KEYS[1], ARGV[1])
  redis.call('DEL', KEYS[2])
else
  redis.call('HSET', KEYS[2], 'tries', ARGV[3])
  redis.call('HDEL', KEYS[2], 'token')
  redis.call('ZADD', KEYS[1], ARGV[4], ARGV[1])
end
return 1
"""

DRAIN_INTERVAL = 1.0
"""Seconds between a drainer's looks at the outbox (one ZRANGEBYSCORE when nothing is due)."""


def outbox_key(records: JobRecords) -> str:
    """The sorted set of pending deliveries (job ids), scored by when each may be tried next."""
    return f"{records.prefix}:webhooks:due"


def delivery_key(records: JobRecords, job_id: str) -> str:
    """One pending delivery: the exact body, URL, delivery id, tries made, the claimer's token."""
    return f"{records.prefix}:webhook:{job_id}"


def lease_seconds(settings: Settings) -> float:
    """How long a claimed try may take before another process may take it over: connect, send
    and answer are each bounded by the timeout, plus a margin for a slow Redis."""
    return 3 * settings.webhook_timeout + 5


@dataclass(frozen=True)
class Claim:
    """One try of one delivery, held by this process until it settles or its lease runs out."""

    job_id: str
    token: str
    body: bytes
    url: str
    delivery_id: str
    tries: int


def enqueue(records: JobRecords, job_id: str, settings: Settings) -> dict[str, Any] | None:
    """Put the job's notice in the outbox, if it has a callback_url and nobody has yet.

    Returns the record's new ``webhook`` field, or None when there is nothing to send (no
    callback_url, not terminal, deleted, already claimed). The body is built once, here, so
    every try (from whichever process) sends the same bytes and the same ``delivery_id``."""
    record = records.get(job_id)
    if record is None or not record.state.terminal:
        return None
    url = record.params.get("callback_url")
    if not url:
        return None
    delivery_id = uuid.uuid4().hex
    if settings.webhook_secret is None:
        status = {"status": "refused", "delivery_id": delivery_id, "attempts": []}
        status["error"] = "no SELFSAMPLE_WEBHOOK_SECRET to sign with"
        if _claim_record(records, job_id, status, None):
            log.warning("job %s: webhook not sent: %s", job_id, status["error"])
            return status
        return None
    status = {"status": "delivering", "delivery_id": delivery_id, "attempts": []}
    body = json.dumps(payload(record, delivery_id), separators=(",", ":"))
    if not _claim_record(records, job_id, status, (body, url)):
        return None
    return status


def take(records: JobRecords, job_id: str, settings: Settings) -> Claim | None:
    """Claim the delivery's next try if it is due and nobody holds it (None otherwise)."""
    script = records.conn.register_script(_TAKE)
    now = time.time()
    token = uuid.uuid4().hex
    args: list[str | float] = [job_id, now, now + lease_seconds(settings), token]
    found = script(keys=[outbox_key(records), delivery_key(records, job_id)], args=args)
    if not found:
        return None
    fields = {text(found[i]): found[i + 1] for i in range(0, len(found), 2)}
    return Claim(
        job_id=job_id,
        token=token,
        body=fields["body"] if isinstance(fields["body"], bytes) else fields["body"].encode(),
        url=text(fields["url"]),
        delivery_id=text(fields["delivery_id"]),
        tries=int(fields.get("tries", 0)),
    )


def due(records: JobRecords, limit: int = 20) -> list[str]:
    """Job ids whose delivery may be tried now, the most overdue first."""
    return members(records.conn.zrangebyscore(outbox_key(records), "-inf", time.time(), start=0, num=limit))


def try_once(records: JobRecords, claim: Claim, settings: Settings) -> float | None:
    """Make the claimed try, record it on the job and settle the outbox entry.

    Returns the seconds until the next try is due, or None once the delivery is settled
    (delivered, failed after its last try, refused, or the job is gone)."""
    record = records.get(claim.job_id)
    if record is None:  # deleted (by its owner or retention) meanwhile: a deleted job is not announced
        _settle(records, claim, None)
        return None
    status = dict(record.webhook or {"delivery_id": claim.delivery_id, "attempts": []})
    status["attempts"] = list(status.get("attempts") or [])
    n = claim.tries + 1
    try:
        target = check(claim.url, settings)  # on every try: settings and DNS may have changed
    except Refused as exc:
        if not status["attempts"] and not exc.retryable:
            status.update(status="refused", error=exc.reason)
            _save(records, claim.job_id, status)
            _settle(records, claim, None)
            log.warning("job %s: webhook not sent: %s", claim.job_id, exc.reason)
            return None
        attempt = {"at": time.time(), "status_code": None, "error": f"not sent: {exc.reason}", "seconds": 0.0}
        retryable = exc.retryable
    else:
        secret = settings.webhook_secret.get_secret_value() if settings.webhook_secret else ""
        attempt, retryable = send(target, claim.body, secret, claim.delivery_id, settings.webhook_timeout)
    status["attempts"].append(attempt)
    ok = attempt["error"] is None
    last = ok or not retryable or n >= settings.webhook_attempts
    status["status"] = "delivered" if ok else "failed" if last else "retrying"
    wait = None if last else settings.webhook_backoff * 2 ** (n - 1)
    _save(records, claim.job_id, status)
    if not _settle(records, claim, wait, tries=n):
        log.warning("job %s: webhook try %d outlived its lease; another process has the delivery", claim.job_id, n)
    if last:
        level = logging.INFO if ok else logging.WARNING
        log.log(level, "job %s: webhook %s after %d tries", claim.job_id, status["status"], len(status["attempts"]))
    return wait


def _settle(records: JobRecords, claim: Claim, wait: float | None, tries: int = 0) -> bool:
    script = records.conn.register_script(_SETTLE)
    when = "" if wait is None else repr(time.time() + wait)
    keys = [outbox_key(records), delivery_key(records, claim.job_id)]
    return bool(script(keys=keys, args=[claim.job_id, claim.token, tries, when]))


def drain(records: JobRecords, settings: Settings, limit: int = 20) -> int:
    """Make one try of every delivery that is due (up to ``limit``); returns how many were tried.
    Safe in any number of processes at once: each try is claimed first."""
    tried = 0
    for job_id in due(records, limit):
        claim = take(records, job_id, settings)
        if claim is not None:
            try_once(records, claim, settings)
            tried += 1
    return tried


def drain_forever(records: JobRecords, settings: Settings, stop: threading.Event) -> None:
    """Drain the outbox every :data:`DRAIN_INTERVAL` seconds until ``stop`` is set; Redis
    trouble or a bug in one try never ends it (the entry is due again after its lease)."""
    while not stop.is_set():
        try:
            busy = drain(records, settings) > 0
        except RedisError as exc:  # Redis restarting: the entries wait there
            log.warning("webhook outbox: Redis unreachable (%s); trying again", exc)
            busy = False
        except Exception:
            log.exception("webhook outbox: drain failed; trying again")
            busy = False
        if not busy:
            stop.wait(DRAIN_INTERVAL)


def start_drainer(records: JobRecords, settings: Settings) -> tuple[threading.Thread, threading.Event]:
    """A daemon thread draining the outbox (worker parents run one, so a notice whose sender
    died is sent by whichever worker is alive); set the event to stop it."""
    stop = threading.Event()
    thread = threading.Thread(target=drain_forever, args=(records, settings, stop), name="webhook-outbox", daemon=True)
    thread.start()
    return thread, stop


def _claim_record(records: JobRecords, job_id: str, status: dict[str, Any], outbox: tuple[str, str] | None) -> bool:
    """Set the record's webhook field if nobody has, and (with ``outbox`` = body and URL) put the
    delivery in the outbox in the same atomic step."""
    script = records.conn.register_script(_ENQUEUE)
    body, url = outbox if outbox is not None else ("", "")
    keys = [records.key(job_id), outbox_key(records), delivery_key(records, job_id)]
    args = [json.dumps(status), job_id, time.time(), body, url, status["delivery_id"]]
    if outbox is None:  # nothing to send: claim the record only
        script = records.conn.register_script(_CLAIM)
        keys, args = [records.key(job_id)], [json.dumps(status)]
    if not script(keys=keys, args=args):
        return False
    _save(records, job_id, status)  # the same value again, through update(): counts the write (seq)
    return True


def _save(records: JobRecords, job_id: str, status: dict[str, Any]) -> None:
    try:
        records.update(job_id, webhook=status)
    except RedisError as exc:  # the delivery goes on; only its record is behind
        log.warning("job %s: could not record the webhook's state (%s)", job_id, exc)
