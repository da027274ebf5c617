"""The notice a completion webhook sends, its signature, and one POST of it to a checked address.

What goes over the wire, and nothing about when or how often: :func:`payload`
is the body (built once per delivery by :func:`worker.outbox.enqueue`),
:func:`sign` its ``X-Selfsample-Signature``, and :func:`send` one try to the
address :func:`worker.callback_urls.check` returned (no second lookup, no
redirects, no proxy, the answer's body never read), reported as the attempt
to record and whether another try may help. The tries, their back-off and the
Redis outbox are in :mod:`worker.outbox`; the design is told in
:mod:`worker.webhooks`.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import time
from datetime import UTC, datetime
from typing import Any

import httpx

from worker.callback_urls import Target
from worker.records import JobRecord, JobState

# One logger for the whole feature (worker.webhooks, worker.outbox and this module).
log = logging.getLogger("worker.webhooks")

EVENT = "job.finished"
SIGNATURE_HEADER = "X-Selfsample-Signature"
TIMESTAMP_HEADER = "X-Selfsample-Timestamp"
DELIVERY_HEADER = "X-Selfsample-Delivery"
EVENT_HEADER = "X-Selfsample-Event"
USER_AGENT = "selfsample-webhook/1"

RETRY_STATUS = frozenset({408, 425, 429})
"""Answers below 500 that mean "try again later"; every 5xx is retried too."""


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


def send(target: Target, body: bytes, secret: str, delivery_id: str, timeout: float) -> tuple[dict[str, Any], bool]:
    """One try of a notice to the checked address; returns what to record and whether another
    try may help (see :func:`_post`)."""
    # An explicit transport: the environment's proxy variables do not apply (a delivery goes
    # straight to the checked address), its CA bundle (SSL_CERT_FILE / SSL_CERT_DIR) does.
    transport = httpx.HTTPTransport(retries=0)
    with httpx.Client(transport=transport, follow_redirects=False, trust_env=False) as client:
        return _post(client, target, body, secret, delivery_id, timeout)


def _post(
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
    error: str | None  # None: delivered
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
