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
  lease (:func:`worker.outbox.lease_seconds`); a claimer killed mid-try leaves an entry due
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

Where it lives:

* here, :mod:`worker.webhooks`: the design (this text) and the fast path, what
  a process where a job ended calls: :func:`notify` (then, in a work horse,
  :func:`wait_for_deliveries`), which runs :func:`deliver` in a thread;
* :mod:`worker.outbox`: the outbox in Redis (its keys and Lua steps,
  :func:`~worker.outbox.enqueue`, :func:`~worker.outbox.take`,
  :func:`~worker.outbox.try_once`, the drainer thread
  :func:`~worker.outbox.start_drainer`);
* :mod:`worker.webhook_post`: what is sent (:func:`~worker.webhook_post.payload`,
  :func:`~worker.webhook_post.sign`, the headers) and one POST of it
  (:func:`~worker.webhook_post.send`);
* :mod:`worker.callback_urls`: which URLs may be called, and the address checked.

The outbox's and the sender's public names are importable from here too
(``webhooks.start_drainer``, ``webhooks.enqueue``, ``webhooks.sign``, ...).
They all log as ``worker.webhooks``.

RQ's own ``rq.webhook.Webhook`` is not used: it is unsigned, tries once,
follows redirects, and sees RQ's statuses, in which a job of ours that failed
or was canceled "finished" (the job function records its outcome and returns).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from worker.outbox import (
    DRAIN_INTERVAL,
    Claim,
    delivery_key,
    drain,
    drain_forever,
    due,
    enqueue,
    lease_seconds,
    outbox_key,
    start_drainer,
    take,
    try_once,
)
from worker.records import JobRecords
from worker.settings import Settings
from worker.webhook_post import (
    DELIVERY_HEADER,
    EVENT,
    EVENT_HEADER,
    RETRY_STATUS,
    SIGNATURE_HEADER,
    TIMESTAMP_HEADER,
    USER_AGENT,
    payload,
    send,
    sign,
)

__all__ = [
    # the fast path, here
    "deliver",
    "notify",
    "wait_for_deliveries",
    # the outbox (worker.outbox)
    "DRAIN_INTERVAL",
    "Claim",
    "delivery_key",
    "drain",
    "drain_forever",
    "due",
    "enqueue",
    "lease_seconds",
    "outbox_key",
    "start_drainer",
    "take",
    "try_once",
    # what is sent (worker.webhook_post)
    "DELIVERY_HEADER",
    "EVENT",
    "EVENT_HEADER",
    "RETRY_STATUS",
    "SIGNATURE_HEADER",
    "TIMESTAMP_HEADER",
    "USER_AGENT",
    "payload",
    "send",
    "sign",
]

log = logging.getLogger(__name__)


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
