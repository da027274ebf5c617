"""Who may see which job: a job belongs to the key that created it.

Every route under ``/v1/jobs/{job_id}`` passes :func:`job_access` first: it
is a dependency of the whole router, so a route added later is covered
without remembering to call anything (the path parameter must be named
``job_id``; the tests try every such route of the OpenAPI schema with
another key). Another key's job answers exactly what a job that never
existed answers, 404 with the same body, so a key cannot even learn that an
id is in use. Operators (``SELFSAMPLE_ADMIN_KEYS``) and callers of a server
without keys see every job.

A job that retention removed (:mod:`worker.retention`) leaves a tombstone for
a while; its owner (or an operator) then gets 410 with the reason instead of
a bare 404.
"""

from __future__ import annotations

from datetime import UTC, datetime

from fastapi import HTTPException, Request

from service.auth import Caller, CallerDep
from service.context import ServicesDep
from worker.records import JobRecord
from worker.retention import Tombstone, read_tombstone


def no_such_job(job_id: str) -> HTTPException:
    """The one 404 of a job route: for a job that does not exist, and for another key's."""
    return HTTPException(404, f"no job {job_id!r}")


def may_see(caller: Caller, owner: str | None) -> bool:
    return caller.sees_all or (owner is not None and owner == caller.id)


def list_owner(caller: Caller) -> str | None:
    """Whose jobs ``GET /v1/jobs`` lists for this caller (None: everyone's)."""
    return None if caller.sees_all else caller.id


def job_access(request: Request, caller: CallerDep, svc: ServicesDep) -> None:
    """404 unless the job in the path is the caller's (or the caller sees all); 410 once expired.

    The record it reads stays on the request (:func:`checked_record`), so a route that
    only shows it reads Redis no second time."""
    job_id = request.path_params.get("job_id")
    if job_id is None:
        return
    records = svc.records
    record = records.get(job_id)
    if record is not None:
        if not may_see(caller, record.owner):
            raise no_such_job(job_id)
        request.state.job_record = record
        return
    tombstone = read_tombstone(records, job_id)
    if tombstone is not None and may_see(caller, tombstone.owner):
        raise HTTPException(410, expired_reason(tombstone))
    raise no_such_job(job_id)


def checked_record(request: Request) -> JobRecord:
    """The job's record as :func:`job_access` read it for this request."""
    record: JobRecord = request.state.job_record
    return record


def expired_reason(t: Tombstone) -> str:
    def day(ts: float) -> str:
        return datetime.fromtimestamp(ts, tz=UTC).strftime("%Y-%m-%d %H:%M UTC")

    return (
        f"job {t.id!r} expired: it finished ({t.state}) on {day(t.finished_at)}, and its record and "
        f"files were removed on {day(t.expired_at)}, past the server's retention of "
        f"{t.retention_days:g} days (SELFSAMPLE_RETENTION_DAYS)"
    )
