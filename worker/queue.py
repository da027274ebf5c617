"""Putting jobs on the RQ queue, taking them off, and counting who works them.

The RQ job id is the service's job id, and the only argument is that id:
the worker fetches everything else (parameters, input file) from the record
and the storage, so a worker on another machine needs no shared disk.

Long jobs: ``job_timeout`` comes from the settings (RQ's 180 s default would
kill every real training run). Lost workers: the job carries ``Retry`` so
that when the worker running it dies (kill -9, OOM, machine loss) RQ's
abandoned-job sweep, tuned by :mod:`worker.rqworker`, puts it back on the
queue, and the next worker resumes it from its checkpoint.
"""

from __future__ import annotations

from redis import Redis
from rq import Callback, Queue, Retry, Worker
from rq.exceptions import InvalidJobOperation, NoSuchJobError
from rq.job import Job, JobStatus

from worker.settings import Settings

JOB_FUNCTION = "worker.job.run_job"
FAILURE_CALLBACK = "worker.callbacks.on_job_failure"


def get_queue(conn: Redis, settings: Settings) -> Queue:
    return Queue(settings.queue_name, connection=conn)


def enqueue(conn: Redis, settings: Settings, job_id: str) -> Job:
    """Queue the job whose record already exists under ``job_id``."""
    return get_queue(conn, settings).enqueue(
        JOB_FUNCTION,
        job_id,
        job_id=job_id,
        job_timeout=settings.job_timeout,
        result_ttl=24 * 3600,
        failure_ttl=7 * 24 * 3600,
        retry=Retry(max=settings.max_retries) if settings.max_retries else None,
        on_failure=Callback(FAILURE_CALLBACK),
        description=f"consolidate {job_id}",
    )


def cancel_queued(conn: Redis, job_id: str) -> bool:
    """Take a job off the queue before any worker starts it; False if it already started."""
    try:
        job = Job.fetch(job_id, connection=conn)
    except NoSuchJobError:
        return False
    if job.get_status() not in (JobStatus.QUEUED, JobStatus.SCHEDULED, JobStatus.DEFERRED):
        return False
    try:
        job.cancel()
    except InvalidJobOperation:
        return False
    return True


def forget(conn: Redis, job_id: str) -> None:
    """Remove RQ's own data about a job (after the record is deleted)."""
    try:
        Job.fetch(job_id, connection=conn).delete()
    except NoSuchJobError:
        pass


def queued_count(conn: Redis, settings: Settings) -> int:
    return get_queue(conn, settings).count


def live_workers(conn: Redis, settings: Settings) -> int:
    """Workers whose heartbeat is current and that listen on this service's queue."""
    return Worker.count(connection=conn, queue=get_queue(conn, settings))
