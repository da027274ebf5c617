"""Job records for the webhook tests: ended jobs with a callback URL, and the settings
that let the worker call a receiver on loopback."""

from __future__ import annotations

import uuid
from typing import Any

from worker.records import JobRecords, JobState
from worker.request import JobRequest
from worker.settings import Settings

SECRET = "worker-side-test-secret"


#: Settings that let webhooks reach a receiver on loopback, on whatever free port it took.
TO_LOOPBACK = dict(
    webhook_allowed_hosts="127.0.0.1",
    webhook_allowed_networks="127.0.0.0/8",
    webhook_allowed_ports="1024-65535",
)


def webhook_settings(**overrides: Any) -> Settings:
    """Webhooks on, to loopback, with short tries and back-offs."""
    values = dict(**TO_LOOPBACK, webhook_secret=SECRET, webhook_attempts=3, webhook_timeout=1.0, webhook_backoff=0.05)
    return Settings(**{**values, **overrides})


def ended_job(records: JobRecords, url: str | None, state: JobState = JobState.succeeded, **fields: Any) -> str:
    """A job created with ``url`` as its callback and moved to ``state``; returns its id."""
    job_id = uuid.uuid4().hex
    params = JobRequest(callback_url=url, label="scan 42").model_dump(mode="json")
    records.create(job_id, params=params, input={"points": 2000}, label="scan 42")
    if state != JobState.queued:
        records.transition(job_id, state, allowed_from={JobState.queued}, message="done", **fields)
    return job_id


#: A result summary as the worker records it.
RESULT = {
    "points": 3000,
    "input_points": 2000,
    "iterations": 12,
    "stop_reason": "max_iterations",
    "files": {"result.ply": {"key": "jobs/x/result.ply", "bytes": 4096}},
}
