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
* **Bounded, off the job's path.** A try has ``webhook_timeout`` seconds;
  connection errors, timeouts, 408/425/429 and 5xx are retried with
  exponential backoff (``webhook_backoff``, doubling) up to
  ``webhook_attempts`` tries, all within :meth:`Settings.webhook_budget`
  (27 s with the defaults). Deliveries run in a background thread. API
  processes and worker parents live on, so nobody waits for them; a work
  horse ends with ``os._exit`` once RQ is done with the job, so
  :class:`worker.rqworker.Worker` waits for its deliveries, at most the
  budget, after the job is already recorded and finished in RQ. A worker
  therefore takes its next job at most ~27 s later, and only when a receiver
  is failing.
* **No server-side request forgery.** Only hosts matched by
  ``SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS`` (empty by default: the feature is off),
  checked at submission by the API (422) and again before sending; http and
  https only; redirects are never followed; proxy variables of the
  environment are ignored (its CA bundle is not); the answer's body is never read.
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
from collections.abc import Iterable
from datetime import UTC, datetime
from typing import Any
from urllib.parse import urlsplit

import httpx
from redis.exceptions import RedisError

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

MAX_ERROR_CHARS = 300

# Set the record's webhook field only if the job exists, is terminal and has
# none yet: the one atomic step that makes a delivery happen once.
# KEYS: the record. ARGV: the field's JSON.
_CLAIM = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
local state = redis.call('HGET', KEYS[1], 'state')
if state ~= '"succeeded"' and state ~= '"failed"' and state ~= '"canceled"' then return 0 end
local current = redis.call('HGET', KEYS[1], 'webhook')
if current and current ~= 'null' then return 0 end
redis.call('HSET', KEYS[1], 'webhook', ARGV[1])
return 1
"""


# -- which URLs may be called ----------------------------------------------------


def _host(name: str) -> str:
    return name.strip().lower().rstrip(".").strip("[]")


def host_allowed(host: str, patterns: Iterable[str]) -> bool:
    """``host`` matches an allowed pattern: the same name (or IP literal), ``*.domain``
    for any name below ``domain`` (not ``domain`` itself), or ``*`` for any host."""
    host = _host(host)
    for pattern in map(_host, patterns):
        if pattern == "*" or pattern == host:
            return True
        if pattern.startswith("*.") and host.endswith(pattern[1:]):
            return True
    return False


def refusal(url: str, settings: Settings) -> str | None:
    """Why this server will not call ``url`` back (None: it will). The API refuses such a
    submission with this reason; the sender checks again, as settings can change."""
    if not settings.webhook_allowed_hosts:
        return (
            "this server sends no webhooks (its SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS is empty); "
            "submit without callback_url, or ask the operator to allow your host"
        )
    parts = urlsplit(url)
    if parts.scheme.lower() not in ("http", "https"):
        return "callback_url must be an http:// or https:// URL"
    host = parts.hostname or ""
    if not host_allowed(host, settings.webhook_allowed_hosts):
        return (
            f"host {host!r} is not one this server may call back "
            "(ask the operator to add it to SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS)"
        )
    return None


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


# -- sending -----------------------------------------------------------------------


_pending: list[threading.Thread] = []
_pending_lock = threading.Lock()


def notify(records: JobRecords, job_id: str, settings: Settings) -> threading.Thread:
    """Deliver the job's notice in a background thread, if it has a callback_url and
    nobody has claimed its delivery yet. Call it after every terminal transition."""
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
    except Exception:  # a delivery must never take anything down with it
        log.exception("job %s: webhook delivery failed unexpectedly", job_id)


def deliver(records: JobRecords, job_id: str, settings: Settings) -> dict[str, Any] | None:
    """Claim the job's delivery and send it, recording every try on the record.

    Returns the record's ``webhook`` field as it ends, or None when there is
    nothing to send (no callback_url, not terminal, deleted, already claimed).
    """
    record = records.get(job_id)
    if record is None or not record.state.terminal:
        return None
    url = record.params.get("callback_url")
    if not url:
        return None
    status: dict[str, Any] = {"status": "delivering", "delivery_id": uuid.uuid4().hex, "attempts": []}
    if not _claim(records, job_id, status):
        return None
    why_not = refusal(url, settings)
    if why_not is not None or settings.webhook_secret is None:
        status.update(status="refused", error=why_not or "no SELFSAMPLE_WEBHOOK_SECRET to sign with")
        _save(records, job_id, status)
        log.warning("job %s: webhook not sent: %s", job_id, status["error"])
        return status
    body = json.dumps(payload(record, status["delivery_id"]), separators=(",", ":")).encode()
    secret = settings.webhook_secret.get_secret_value()
    deadline = time.monotonic() + settings.webhook_budget()
    # An explicit transport: the environment's proxy variables do not apply (a delivery goes
    # straight to the allowed host), its CA bundle (SSL_CERT_FILE / SSL_CERT_DIR) does.
    transport = httpx.HTTPTransport(retries=0)
    with httpx.Client(transport=transport, follow_redirects=False, trust_env=False) as client:
        for n in range(1, settings.webhook_attempts + 1):
            timeout = max(0.1, min(settings.webhook_timeout, deadline - time.monotonic()))
            attempt, retryable = _try(client, url, body, secret, status["delivery_id"], timeout)
            status["attempts"].append(attempt)
            wait = settings.webhook_backoff * 2 ** (n - 1)
            ok = attempt["error"] is None
            last = ok or not retryable or n == settings.webhook_attempts or time.monotonic() + wait > deadline
            status["status"] = "delivered" if ok else "failed" if last else "retrying"
            _save(records, job_id, status)
            if last:
                break
            time.sleep(wait)
    level = logging.INFO if status["status"] == "delivered" else logging.WARNING
    log.log(level, "job %s: webhook %s after %d tries", job_id, status["status"], len(status["attempts"]))
    return status


def _try(
    client: httpx.Client, url: str, body: bytes, secret: str, delivery_id: str, timeout: float
) -> tuple[dict[str, Any], bool]:
    """One POST; returns what to record and whether another try may help."""
    timestamp = str(int(time.time()))
    headers = {
        "Content-Type": "application/json",
        "User-Agent": USER_AGENT,
        EVENT_HEADER: EVENT,
        DELIVERY_HEADER: delivery_id,
        TIMESTAMP_HEADER: timestamp,
        SIGNATURE_HEADER: sign(secret, timestamp, body),
    }
    at, started = time.time(), time.monotonic()
    code: int | None = None
    retryable = False
    try:
        with client.stream("POST", url, content=body, headers=headers, timeout=timeout) as answer:
            code = answer.status_code  # the body is never read: a receiver cannot stall us with it
            location = answer.headers.get("location", "")
    except httpx.TimeoutException:
        error, retryable = f"no answer within {timeout:.1f} s", True
    except httpx.HTTPError as exc:
        error, retryable = f"{type(exc).__name__}: {exc}"[:MAX_ERROR_CHARS], True
    except Exception as exc:  # e.g. httpx.InvalidURL: a URL no later try can send to
        error = f"cannot send to this callback_url ({type(exc).__name__}: {exc})"[:MAX_ERROR_CHARS]
    else:
        if 200 <= code < 300:
            error = None
        elif 300 <= code < 400:
            error = f"redirect to {location[:200]!r} not followed (webhooks never follow redirects)"
        elif code >= 500 or code in RETRY_STATUS:
            error, retryable = f"the receiver answered HTTP {code}", True
        else:
            error = f"the receiver refused the notice (HTTP {code}); not retried"
    attempt = {"at": at, "status_code": code, "error": error, "seconds": round(time.monotonic() - started, 3)}
    return attempt, retryable


def _claim(records: JobRecords, job_id: str, status: dict[str, Any]) -> bool:
    script = records.conn.register_script(_CLAIM)
    if not script(keys=[records.key(job_id)], args=[json.dumps(status)]):
        return False
    _save(records, job_id, status)  # the same value again, through update(): counts the write (seq)
    return True


def _save(records: JobRecords, job_id: str, status: dict[str, Any]) -> None:
    try:
        records.update(job_id, webhook=status)
    except RedisError as exc:  # the delivery goes on; only its record is behind
        log.warning("job %s: could not record the webhook's state (%s)", job_id, exc)
