"""Creating a job: store its scan, write its record, put it on the queue, all or nothing.

The API calls this once an upload has passed its checks; anything else that
submits jobs (tests, scripts) calls the same function, so a job always has
its input in storage before a record points at it, and a failure at any
step removes what the earlier steps made (no orphan record, file or job).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from redis import Redis

from selfsample.params import JobParams

from worker import queue as jobqueue
from worker.keys import job_key, job_prefix
from worker.records import JobRecord, JobRecords
from worker.settings import Settings
from worker.storage import Storage

log = logging.getLogger(__name__)


def create_job(
    conn: Redis,
    records: JobRecords,
    storage: Storage,
    settings: Settings,
    *,
    job_id: str,
    input_path: Path,
    fmt: str,
    params: JobParams,
    input_info: dict[str, Any],
    fingerprint: str | None = None,
    owner: str | None = None,
) -> JobRecord:
    """Store ``input_path`` (already checked by the caller) and queue a job for it."""
    ext = "ply" if fmt == "ply" else "xyz"
    key = job_key(job_id, f"input.{ext}")
    try:
        storage.put_file(key, input_path)
        record = records.create(
            job_id,
            params=params.model_dump(mode="json"),
            input={**input_info, "format": fmt, "key": key, "filename_local": f"input.{ext}"},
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
    for step in (lambda: storage.delete_prefix(job_prefix(job_id)), lambda: records.delete(job_id)):
        try:
            step()
        except Exception:
            log.exception("job %s: could not undo a failed submission step", job_id)
