"""What the job record says when a job's worker is lost.

The job function records its own outcome, success or failure. What it cannot
record is its own death: a work horse killed by the OOM killer, a worker
killed with ``kill -9``, a machine that dropped off the network. RQ notices
those, in the worker parent (horse died) or in another worker's
abandoned-job sweep (whole worker gone), and calls in here; the record then
says the job was re-queued (RQ retries it) or, with no retries left, failed.

This runs in worker parents, so it must stay free of torch imports.
"""

from __future__ import annotations

import logging
from typing import Any

from redis import Redis
from rq.job import Job

from worker import webhooks
from worker.records import ACTIVE_STATES, JobRecords, JobState
from worker.settings import get_settings

log = logging.getLogger(__name__)


def record_worker_loss(conn: Redis, job: Job, reason: str) -> None:
    """Move the record to queued (RQ will retry) or failed (no retries left)."""
    settings = get_settings()
    records = JobRecords(conn, settings.redis_prefix)
    record = records.get(job.id)
    if record is None or record.state.terminal:
        return
    iteration = (record.progress or {}).get("iteration")
    where = f" at iteration {iteration}" if iteration else ""
    if job.should_retry:
        left = job.retries_left - 1 if job.retries_left else 0
        records.transition(
            job.id,
            JobState.queued,
            allowed_from=ACTIVE_STATES,
            message=f"{reason}{where}; re-queued to resume from its last checkpoint ({left} retries left)",
        )
    else:
        error = f"{reason}{where}, and the job was already retried {settings.max_retries} times"
        records.transition(job.id, JobState.failed, allowed_from=ACTIVE_STATES, message=error, error=error)
        webhooks.notify(records, job.id, settings)
    log.warning("job %s: %s", job.id, reason)


def on_job_failure(job: Job, connection: Redis, exc_type: Any, exc_value: Any, tb: Any) -> None:
    """RQ failure callback; the job function records its own errors, so only losses land here."""
    name = getattr(exc_type, "__name__", str(exc_type))
    if name == "AbandonedJobError":
        record_worker_loss(connection, job, "the worker running this job stopped sending heartbeats")
    elif name == "JobTimeoutException":
        settings = get_settings()
        error = f"the job ran longer than the service's limit of {settings.job_timeout} s and was stopped"
        records = JobRecords(connection, settings.redis_prefix)
        records.transition(job.id, JobState.failed, allowed_from=ACTIVE_STATES, message=error, error=error)
        webhooks.notify(records, job.id, settings)
    else:
        record_worker_loss(connection, job, f"the job raised {name}: {exc_value}")
