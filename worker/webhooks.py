"""Completion webhooks: one signed POST to a job's ``callback_url`` when the job ends.

A station that submits with ``callback_url`` learns that its job succeeded,
failed or was canceled without polling. The design, and why:

* **Once per job, from wherever it ended.** A job becomes terminal in its job
  process (succeeded, failed, canceled while running or before it started),
  in a worker parent (worker lost, time limit) or in the API (canceled while
  queued). Each of those calls :func:`notify` after its transition. The
  delivery is claimed atomically on the record (the ``webhook`` field is set
  only if the job is terminal and has none yet), so however many paths race,
  one delivery goes out and the others find it claimed.
* **Signed.** HMAC-SHA256 with ``SELFSAMPLE_WEBHOOK_SECRET`` over
  ``timestamp + "." + body``, the exact bytes sent: ``X-Selfsample-Signature:
  sha256=<hex>`` and ``X-Selfsample-Timestamp: <unix seconds>``. The receiver
  checks the body and refuses old timestamps (replays). Every try is signed
  afresh with its own timestamp; the body, and its ``delivery_id``, stay the
  same, so a receiver can drop a duplicate.
* **At least once, from Redis.** A delivery lives in an outbox in Redis (see
  "the outbox" below), put there in the same atomic step as the claim, with
  its body built once. The process where the job ended follows it at once in
  a background thread (the fast path), and every worker parent drains the
  outbox in a thread of its own, so a notice whose sender was killed, in a
  try or in the back-off, is sent by whichever worker is alive: the same
  body and ``delivery_id`` on every try. Each try is claimed atomically with a
  lease (:func:`lease_seconds`); a claimer killed mid-try leaves an entry due
  again once its lease ends. A receiver may therefore get a notice twice (the
  sender died between its 2xx and the record), never zero times while a
  worker runs.
* **Bounded, off the job's path.** A try has ``webhook_timeout`` seconds;
  connection errors, timeouts, 408/425/429 and 5xx are retried with
  exponential backoff (``webhook_backoff``, doubling) up to
  ``webhook_attempts`` tries, (27 s with the defaults, :meth:`Settings.webhook_budget`).
  API processes and worker parents live on, so nobody waits for them; a work
  horse ends with ``os._exit`` once RQ is done with the job, so
  :class:`worker.rqworker.Worker` waits for its deliveries, at most the
  budget, after the job is already recorded and finished in RQ. A worker
  therefore takes its next job at most ~27 s later, and only when a receiver
  is failing; a horse cut off sooner leaves the rest to the outbox.
* **No server-side request forgery.** Only hosts matched by
  ``SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS`` (empty by default: the feature is off),
  on ports of ``SELFSAMPLE_WEBHOOK_ALLOWED_PORTS`` (80 and 443 by default);
  the host is resolved and every address it gives must be public (not
  loopback, private, link-local, multicast, reserved or unspecified, nor an
  IPv4-mapped, 6to4, NAT64 or Teredo address leading to one) unless it lies in
  ``SELFSAMPLE_WEBHOOK_ALLOWED_NETWORKS``. Integer, hex or octal spellings of
  an address are whatever the resolver makes of them, and are judged as that.
  Checked at submission by the API (422) and again before every try; the try
  connects to the very address checked (no second lookup: DNS rebinding), with
  the URL's host as Host header and, for https, as SNI and certificate name.
  http and https only; redirects are never followed; proxy variables of the
  environment are ignored (its CA bundle is not); the answer's body is never
  read, and the owner sees only its status code and a fixed reason.
* **Recorded, never fatal.** Every try lands in the record's ``webhook`` field,
  which ``GET /v1/jobs/{id}`` shows; a delivery that fails changes nothing
  else about the job.

RQ's own ``rq.webhook.Webhook`` is not used: it is unsigned, tries once,
follows redirects, and sees RQ's statuses, in which a job of ours that failed
or was canceled "finished" (the job function records its outcome and returns).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import threading
import time
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import httpx
from redis.exceptions import RedisError

from worker.callback_urls import Refused, Target, check
from worker.records import JobRecord, JobRecords, JobState
from worker.settings import Settings

log = logging.getLogger(__name__)

EVENT = "job.finished"
SIGNATURE_HEADER = "X-Selfsample-Signature"
TIMESTAMP_HEADER = "X-Selfsample-Timestamp"
DELIVERY_HEADER = "X-Selfsample-Delivery"
EVENT_HEADER = "X-Selfsample-Event"
USER_AGENT = "selfsample-webhook/1"

RETRY_STATUS = frozenset({408, 425, 429})
"""Answers below 500 that mean "try again later"; every 5xx is retried too."""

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


# -- what is sent ------------------------------------------------------------------


def sign(secret: str, timestamp: str, body: bytes) -> str:
    """The signature header's value: HMAC-SHA256 of ``timestamp.body``."""
    mac = hmac.new(secret.encode(), timestamp.encode() + b"." + body, hashlib.sha256)
    return "sha256=" + mac.hexdigest()


def payload(record: JobRecord, delivery_id: str) -> dict[str, Any]:
    """The notice: what a station needs to act on the outcome (URLs are relative to the API)."""
    base = f"/v1/jobs/{record.id}"
    summary = None
    if record.result:
        summary = {k: v for k, v in record.result.items() if k != "files"}
        summary["files"] = {name: f.get("bytes", 0) for name, f in record.result.get("files", {}).items()}
    finished = record.finished_at
    return {
        "event": EVENT,
        "delivery_id": delivery_id,
        "job_id": record.id,
        "state": record.state.value,
        "label": record.label,
        "finished_at": datetime.fromtimestamp(finished, tz=UTC).isoformat() if finished else None,
        "job_url": base,
        "result_url": f"{base}/result?format=ply" if record.state == JobState.succeeded else None,
        "summary": summary,
        "error": record.error,
    }


# -- the outbox ----------------------------------------------------------------------
#
# A pending delivery lives in Redis, not in a thread: ``<prefix>:webhooks:due``, a sorted
# set of job ids scored by when the next try may start, and ``<prefix>:webhook:<job id>``,
# a hash with the exact body, the URL, the delivery id, the tries made and, while a try
# runs, its claimer's token. Claiming an entry moves its score to the end of a lease, so
# a claimer killed mid-try leaves an entry that is due again once the lease runs out;
# a retry puts it back with the back-off as its score. Any process may drain it.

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
    fields = {_text(found[i]): found[i + 1] for i in range(0, len(found), 2)}
    return Claim(
        job_id=job_id,
        token=token,
        body=fields["body"] if isinstance(fields["body"], bytes) else fields["body"].encode(),
        url=_text(fields["url"]),
        delivery_id=_text(fields["delivery_id"]),
        tries=int(fields.get("tries", 0)),
    )


def due(records: JobRecords, limit: int = 20) -> list[str]:
    """Job ids whose delivery may be tried now, the most overdue first."""
    ids: list[bytes] = records.conn.zrangebyscore(outbox_key(records), "-inf", time.time(), start=0, num=limit)
    return [_text(i) for i in ids]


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
        # An explicit transport: the environment's proxy variables do not apply (a delivery goes
        # straight to the checked address), its CA bundle (SSL_CERT_FILE / SSL_CERT_DIR) does.
        transport = httpx.HTTPTransport(retries=0)
        with httpx.Client(transport=transport, follow_redirects=False, trust_env=False) as client:
            attempt, retryable = _try(client, target, claim.body, secret, claim.delivery_id, settings.webhook_timeout)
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


# -- sending from the process where the job ended -------------------------------------


_pending: list[threading.Thread] = []
_pending_lock = threading.Lock()


def notify(records: JobRecords, job_id: str, settings: Settings) -> threading.Thread:
    """Put the job's notice in the outbox and follow it here in a background thread, if it has
    a callback_url and nobody has claimed its delivery yet. Call it after every terminal
    transition. The thread is the fast path; the outbox makes it survive this process."""
    thread = threading.Thread(target=_deliver_logged, args=(records, job_id, settings), name=f"webhook-{job_id}")
    with _pending_lock:
        _pending[:] = [t for t in _pending if t.is_alive()]
        _pending.append(thread)
    thread.start()
    return thread


def wait_for_deliveries(timeout: float) -> None:
    """Join this process's deliveries for at most ``timeout`` seconds in all
    (a work horse, before it exits)."""
    deadline = time.monotonic() + timeout
    with _pending_lock:
        threads = list(_pending)
    for thread in threads:
        thread.join(max(0.0, deadline - time.monotonic()))


def _deliver_logged(records: JobRecords, job_id: str, settings: Settings) -> None:
    try:
        deliver(records, job_id, settings)
    except Exception:  # a delivery must never take anything down with it; the outbox keeps it
        log.exception("job %s: webhook delivery failed unexpectedly", job_id)


def deliver(records: JobRecords, job_id: str, settings: Settings) -> dict[str, Any] | None:
    """Enqueue the job's notice and follow it through its tries here, recording each on the record.

    Returns the record's ``webhook`` field as it ends, or None when there is nothing to send
    (no callback_url, not terminal, deleted, already claimed). Another process (a worker's
    drainer) may make some of the tries; this waits for them, at most the budget plus a lease.
    """
    status = enqueue(records, job_id, settings)
    if status is None or status["status"] == "refused":
        return status
    deadline = time.monotonic() + settings.webhook_budget() + lease_seconds(settings)
    while time.monotonic() < deadline:
        claim = take(records, job_id, settings)
        if claim is not None:
            wait = try_once(records, claim, settings)
            if wait is None:
                break
            time.sleep(wait)
        elif not records.conn.exists(delivery_key(records, job_id)):
            break  # settled by another process
        else:
            time.sleep(0.05)  # held by another process, or not due yet
    record = records.get(job_id)
    return None if record is None else record.webhook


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


def _text(value: bytes | str) -> str:
    return value.decode() if isinstance(value, bytes) else value


def _try(
    client: httpx.Client, target: Target, body: bytes, secret: str, delivery_id: str, timeout: float
) -> tuple[dict[str, Any], bool]:
    """One POST to the checked address (Host header and, for https, SNI and the certificate's
    name stay the URL's host); returns what to record and whether another try may help.

    What is recorded is the status code and a fixed reason: the job's owner never sees the
    receiver's text, its headers (a redirect's Location) or an error message built from them."""
    timestamp = str(int(time.time()))
    headers = {
        "Host": target.host_header(),
        "Content-Type": "application/json",
        "User-Agent": USER_AGENT,
        EVENT_HEADER: EVENT,
        DELIVERY_HEADER: delivery_id,
        TIMESTAMP_HEADER: timestamp,
        SIGNATURE_HEADER: sign(secret, timestamp, body),
    }
    extensions = {"sni_hostname": target.host} if target.scheme == "https" else None
    at, started = time.time(), time.monotonic()
    code: int | None = None
    retryable = False
    try:
        with client.stream(
            "POST", target.url(), content=body, headers=headers, timeout=timeout, extensions=extensions
        ) as answer:
            code = answer.status_code  # the body is never read: a receiver cannot stall us with it
    except httpx.TimeoutException:
        error, retryable = f"no answer within {timeout:.1f} s", True
    except httpx.ConnectError as exc:
        log.info("webhook to %s (%s): %s", target.host, target.address, exc)
        error, retryable = "could not connect to the receiver", True
    except httpx.HTTPError as exc:
        log.info("webhook to %s (%s): %r", target.host, target.address, exc)
        error, retryable = f"the exchange with the receiver failed ({type(exc).__name__})", True
    except Exception as exc:  # a URL no later try can send to
        log.info("webhook to %s (%s): %r", target.host, target.address, exc)
        error = f"cannot send to this callback_url ({type(exc).__name__})"
    else:
        if 200 <= code < 300:
            error = None
        elif 300 <= code < 400:
            error = f"the receiver answered HTTP {code}, a redirect: not followed (webhooks never follow redirects)"
        elif code >= 500 or code in RETRY_STATUS:
            error, retryable = f"the receiver answered HTTP {code}", True
        else:
            error = f"the receiver refused the notice (HTTP {code}); not retried"
    attempt = {"at": at, "status_code": code, "error": error, "seconds": round(time.monotonic() - started, 3)}
    return attempt, retryable


def _save(records: JobRecords, job_id: str, status: dict[str, Any]) -> None:
    try:
        records.update(job_id, webhook=status)
    except RedisError as exc:  # the delivery goes on; only its record is behind
        log.warning("job %s: could not record the webhook's state (%s)", job_id, exc)
