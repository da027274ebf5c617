"""Canceling and deleting a job: the state changes a caller asks for, after submission.

:mod:`worker.submission` makes a job and :mod:`worker.retention` expires old
ones; this module owns what happens in between when a client asks: cancel
(set the cancel flag, and take a still-queued job off the queue and record it
``canceled``) and delete (take a queued job off the queue, then remove the
record, RQ's data and every stored file). Refusals are the
:class:`LifecycleRefused` errors below; they know nothing of HTTP (the API
maps them to 409s, :mod:`service.routes.jobs`).

Both take the record the caller has just read, so a job that does not exist
is the caller's answer to give, not this module's.
"""

from __future__ import annotations

from worker import queue as jobqueue
from worker import webhooks
from worker.keys import job_prefix
from worker.records import ACTIVE_STATES, JobRecord, JobRecords, JobState
from worker.settings import Settings
from worker.storage import Storage


class LifecycleRefused(Exception):
    """A cancel or delete that changed nothing."""

    def __init__(self, job_id: str, state: JobState, message: str) -> None:
        super().__init__(message)
        self.job_id = job_id
        self.state = state


class AlreadyFinished(LifecycleRefused):
    """Cancel of a job that is already succeeded, failed or canceled."""

    def __init__(self, job_id: str, state: JobState) -> None:
        super().__init__(job_id, state, f"the job already {state.value}; nothing to cancel")


class StillRunning(LifecycleRefused):
    """Delete of a job a worker holds (or has just started): it must be canceled first."""

    def __init__(self, job_id: str, state: JobState, message: str | None = None) -> None:
        super().__init__(job_id, state, message or f"the job is {state.value}; cancel it first, then delete it")


def cancel_job(records: JobRecords, settings: Settings, record: JobRecord) -> JobRecord | None:
    """Ask ``record``'s job to stop; returns the record as it is now (None: deleted meanwhile).

    A queued job is taken off the queue and recorded ``canceled`` at once (and its
    webhook sent, as no worker will see it); a running one keeps running until its
    worker sees the flag (well under a second of training) and ends it ``canceled``.
    Raises :class:`AlreadyFinished` for a terminal job.
    """
    job_id = record.id
    if record.state.terminal:
        raise AlreadyFinished(job_id, record.state)
    records.request_cancel(job_id)  # first, so a worker starting it right now sees it
    if record.state == JobState.queued and jobqueue.cancel_queued(records.conn, job_id):
        records.transition(job_id, JobState.canceled, allowed_from={JobState.queued}, message="canceled while queued")
        webhooks.notify(records, job_id, settings)  # no worker will see this job
    return records.get(job_id)


def delete_job(records: JobRecords, storage: Storage, record: JobRecord) -> None:
    """Remove ``record``'s job: its record, RQ's data about it and all its stored files.

    A queued job is taken off the queue first (flagged canceled, so a worker that
    starts it anyway stops); a job a worker holds raises :class:`StillRunning`,
    as does a queued one that a worker started just now. The record goes before
    the files, so a file cached meanwhile (a preview, a converted result) is
    removed by its writer (:func:`service.job_cache.write_cache`).
    """
    job_id = record.id
    if record.state == JobState.queued:
        records.request_cancel(job_id)
        if not jobqueue.cancel_queued(records.conn, job_id):
            raise StillRunning(job_id, record.state, "the job has just started; cancel it, then delete it")
    elif record.state in ACTIVE_STATES:
        raise StillRunning(job_id, record.state)
    records.delete(job_id)
    jobqueue.forget(records.conn, job_id)
    storage.delete_prefix(job_prefix(job_id))
