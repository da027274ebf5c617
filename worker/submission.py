"""Submitting a job: idempotency replay, per-owner admission, then creation, all or nothing.

:func:`submit` is what the API calls once an upload has passed its checks:
a retried request with the same idempotency key gets the job the first one
made (:mod:`worker.idempotency`), an owner at its active-job limit is
refused (:mod:`worker.slots`), and otherwise :func:`create_job` stores the
scan, writes the record and queues the job. Refusals are the
:class:`SubmissionRefused` errors below; they carry what a caller needs to
answer them (the limit, how long to wait) and know nothing of HTTP.

Anything else that creates jobs (tests, scripts) calls :func:`create_job`,
so a job always has its input in storage before a record points at it, and
a failure at any step removes what the earlier steps made (no orphan
record, file, slot, idempotency key or job).
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from redis import Redis

from worker import queue as jobqueue
from worker.idempotency import IdempotencyKeys
from worker.keys import input_name, job_key, job_prefix
from worker.records import JobRecord, JobRecords
from worker.request import JobRequest
from worker.settings import Settings
from worker.slots import Slots
from worker.storage import Storage

log = logging.getLogger(__name__)

QUEUE_FULL_RETRY_AFTER = 30
"""Seconds an owner at its active-job limit is told to wait before submitting again."""


class SubmissionRefused(Exception):
    """A submission that made no job (and left nothing behind)."""


class QueueFull(SubmissionRefused):
    """The owner already has the most queued or running jobs the settings allow."""

    def __init__(self, owner: str, limit: int, retry_after: int = QUEUE_FULL_RETRY_AFTER) -> None:
        super().__init__(f"{owner} already has {limit} queued or running jobs")
        self.owner = owner
        self.limit = limit
        self.retry_after = retry_after


class IdempotencyPending(SubmissionRefused):
    """The idempotency key names a job that has no record: its first submission is
    still being created, or the job was deleted since."""

    def __init__(self, job_id: str) -> None:
        super().__init__(f"the idempotency key names job {job_id}, which has no record")
        self.job_id = job_id


class IdempotencyConflict(SubmissionRefused):
    """The idempotency key was used for another file or other parameters."""

    def __init__(self, job_id: str) -> None:
        super().__init__(f"the idempotency key names job {job_id}, made from another file or parameters")
        self.job_id = job_id


@dataclass
class Submitted:
    record: JobRecord
    replayed: bool = False
    """True when ``record`` is the job an earlier submission with the same key made."""


def submit(
    conn: Redis,
    records: JobRecords,
    storage: Storage,
    settings: Settings,
    *,
    owner: str,
    idempotency_key: str | None,
    fingerprint: str,
    input_path: Path,
    fmt: str,
    params: JobRequest,
    input_info: dict[str, Any],
) -> Submitted:
    """Make a job of a checked upload, or return the job ``idempotency_key`` already names.

    ``fingerprint`` identifies the file and parameters (the same upload has the
    same one): a replay with another fingerprint is refused. Raises a
    :class:`SubmissionRefused`; on any failure the slot and the key are given back.
    """
    job_id = uuid.uuid4().hex
    keys = IdempotencyKeys(records)
    if idempotency_key:
        existing = keys.claim(owner, idempotency_key, job_id, settings.idempotency_ttl)
        if existing is not None:
            return Submitted(_replay(records, existing, fingerprint), replayed=True)
    try:
        slots = _admit(records, settings, owner, job_id)
        try:
            record = create_job(
                conn,
                records,
                storage,
                settings,
                job_id=job_id,
                input_path=input_path,
                fmt=fmt,
                params=params,
                input_info=input_info,
                fingerprint=fingerprint,
                owner=owner,
            )
        except BaseException:
            slots.release(owner, job_id)
            raise
    except BaseException:
        if idempotency_key:
            keys.release(owner, idempotency_key, job_id)
        raise
    return Submitted(record)


def _admit(records: JobRecords, settings: Settings, owner: str, job_id: str) -> Slots:
    """Hold one of the owner's active-job slots for ``job_id``, or raise :class:`QueueFull`.

    One station (or a leaked key) must not fill the queue for everyone: each
    owner may have ``max_active_jobs_per_key`` jobs queued or running at once
    (0: no limit).
    """
    slots = Slots(records)
    limit = settings.max_active_jobs_per_key
    if limit and not slots.reserve(owner, job_id, limit):
        raise QueueFull(owner, limit)
    return slots


def _replay(records: JobRecords, job_id: str, fingerprint: str) -> JobRecord:
    record = records.get(job_id)
    if record is None:
        raise IdempotencyPending(job_id)
    if record.fingerprint != fingerprint:
        raise IdempotencyConflict(job_id)
    return record


def create_job(
    conn: Redis,
    records: JobRecords,
    storage: Storage,
    settings: Settings,
    *,
    job_id: str,
    input_path: Path,
    fmt: str,
    params: JobRequest,
    input_info: dict[str, Any],
    fingerprint: str | None = None,
    owner: str | None = None,
) -> JobRecord:
    """Store ``input_path`` (already checked by the caller) and queue a job for it.

    The record keeps ``params`` as the client sent them (what the API shows) and, as
    ``resolved_params``, with the mode's defaults filled in (what the worker runs)."""
    name = input_name(fmt)
    key = job_key(job_id, name)
    try:
        storage.put_file(key, input_path)
        record = records.create(
            job_id,
            params=params.model_dump(mode="json"),
            # the one resolve, of the engine's part: the worker runs these
            resolved_params=params.engine_params().resolved().model_dump(mode="json"),
            input={**input_info, "format": fmt, "key": key, "filename_local": name},
            label=params.label,
            fingerprint=fingerprint,
            owner=owner,
        )
        jobqueue.enqueue(conn, settings, job_id)
    except BaseException:
        _undo(records, storage, job_id)
        raise
    return record


def _undo(records: JobRecords, storage: Storage, job_id: str) -> None:
    """Best-effort removal of a half-created job; each step runs even if another fails
    (with Redis down, the record cannot be deleted but the stored file still can)."""
    steps: tuple[Callable[[], object], ...] = (
        lambda: storage.delete_prefix(job_prefix(job_id)),
        lambda: records.delete(job_id),
    )
    for step in steps:
        try:
            step()
        except Exception:
            log.exception("job %s: could not undo a failed submission step", job_id)
