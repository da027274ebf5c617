"""Retention: a finished job's files and record go once it is older than the setting.

Nothing else removes a job its owner forgot, so without this the storage and
Redis grow with every scan. A sweep removes every terminal job (succeeded,
failed, canceled) whose ``finished_at`` lies more than ``retention_days`` in
the past: first its files, then, only once they are gone, its record,
indexes, event stream and RQ data. A small tombstone stays for
:data:`TOMBSTONE_TTL`, so the API can answer 410 with the reason, not a bare
404. ``retention_days = 0`` turns retention off (jobs stay until deleted);
negative values are refused by the settings.

Candidates come from the terminal states' indexes, which are scored by
creation time: a job that finished before the cutoff was created before it,
so only jobs created before the cutoff are read, and the few of those that
finished after it (they queued or ran across the cutoff) are skipped.

It runs from ``selfsample gc`` (:mod:`worker.gc_command`) and from every
worker's maintenance (:mod:`worker.rqworker`): there at most once per
``gc_interval`` across all workers (a Redis key with that expiry elects the
one that sweeps), and at most :data:`SWEEP_BATCH` jobs at a time, so an idle
worker never stalls on a backlog; the rest go at the next maintenance.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field

from redis import Redis

from worker import queue as jobqueue
from worker.keys import job_prefix
from worker.records import TERMINAL_STATES, JobRecord, JobRecords
from worker.replies import members, text
from worker.settings import Settings
from worker.storage import Storage, open_storage

log = logging.getLogger(__name__)

DAY = 24 * 3600.0
TOMBSTONE_TTL = 30 * 24 * 3600
"""Seconds an expired job's tombstone is kept (then the job answers 404 like any unknown id)."""

SWEEP_BATCH = 200
"""Most jobs one periodic sweep removes."""

_CHUNK = 500


@dataclass(frozen=True)
class Tombstone:
    """What is left of an expired job: enough to say whose it was and why it went."""

    id: str
    owner: str | None
    state: str
    finished_at: float
    expired_at: float
    retention_days: float


@dataclass
class SweepReport:
    cutoff: float | None = None
    """Jobs that finished before this (Unix seconds) are due; None: retention is off."""
    expired: list[str] = field(default_factory=list)
    """Removed (or, in a dry run, due) job ids, oldest first per state."""
    failed: dict[str, str] = field(default_factory=dict)
    """Due jobs whose files could not be removed, and why: kept, retried next sweep."""
    more: bool = False
    """The sweep stopped at its limit; more jobs may be due."""


def tombstone_key(records: JobRecords, job_id: str) -> str:
    return f"{records.prefix}:gone:{job_id}"


def read_tombstone(records: JobRecords, job_id: str) -> Tombstone | None:
    raw = records.conn.get(tombstone_key(records, job_id))
    return None if raw is None else Tombstone(**json.loads(raw))


def sweep(
    records: JobRecords,
    storage: Storage,
    retention_days: float,
    *,
    now: float | None = None,
    limit: int | None = None,
    dry_run: bool = False,
) -> SweepReport:
    """Remove the finished jobs past ``retention_days`` as of ``now`` (default: the clock)."""
    if retention_days <= 0:
        return SweepReport()
    now = time.time() if now is None else now
    cutoff = now - retention_days * DAY
    report = SweepReport(cutoff=cutoff)
    for state in sorted(TERMINAL_STATES, key=lambda s: s.value):
        index = records.state_key(state)
        offset = 0  # a removed job leaves the index: the next chunk starts after the kept ones
        while ids := members(records.conn.zrangebyscore(index, "-inf", cutoff, start=offset, num=_CHUNK)):
            kept = len(ids)
            for record in _finished_before(records, ids, cutoff):
                if limit is not None and len(report.expired) >= limit:
                    report.more = True
                    return report
                if dry_run:
                    report.expired.append(record.id)
                    continue
                problem = _expire(records, storage, record, now, retention_days)
                if problem:
                    report.failed[record.id] = problem
                    log.warning("retention: job %s is due but kept: %s", record.id, problem)
                else:
                    report.expired.append(record.id)
                    kept -= 1
            offset += kept
    return report


def _finished_before(records: JobRecords, ids: list[str], cutoff: float) -> list[JobRecord]:
    """The terminal jobs among ``ids`` that finished before ``cutoff``."""
    with records.conn.pipeline(transaction=False) as pipe:
        for job_id in ids:
            pipe.hmget(records.key(job_id), ["finished_at", "updated_at"])
        stamps = pipe.execute()
    due = []
    for job_id, (finished, updated) in zip(ids, stamps, strict=True):
        stamp = json.loads(finished) if finished is not None else None
        if stamp is None and updated is not None:
            stamp = json.loads(updated)
        if stamp is None or stamp >= cutoff:
            continue
        record = records.get(text(job_id))
        if record is not None and record.state.terminal:
            due.append(record)
    return due


def _expire(records: JobRecords, storage: Storage, record: JobRecord, now: float, retention_days: float) -> str | None:
    """Remove one job; returns why it could not be, or None once it is gone."""
    try:
        storage.delete_prefix(job_prefix(record.id))
        left = [key for key in _file_keys(record) if storage.exists(key)]
    except Exception as exc:  # any backend's failure: keep the record, retry next sweep
        return f"the storage failed: {exc}"
    if left:
        return f"{len(left)} of its files are still in the storage (first: {left[0]})"
    tombstone = Tombstone(
        id=record.id,
        owner=record.owner,
        state=record.state.value,
        finished_at=record.finished_at or record.updated_at,
        expired_at=now,
        retention_days=retention_days,
    )
    records.conn.set(tombstone_key(records, record.id), json.dumps(asdict(tombstone)), ex=TOMBSTONE_TTL)
    records.delete(record.id)
    jobqueue.forget(records.conn, record.id)
    try:  # again, now the record is gone: a preview cached while the files went (service.routes.preview)
        storage.delete_prefix(job_prefix(record.id))
    except Exception as exc:
        log.warning("job %s: a file written during its removal may remain (%s)", record.id, exc)
    return None


def _file_keys(record: JobRecord) -> list[str]:
    """The storage keys the record knows of: checked after the prefix is deleted, because
    a local store's recursive delete does not report what it could not remove."""
    keys = [record.input["key"]] if record.input.get("key") else []
    for info in ((record.result or {}).get("files") or {}).values():
        if isinstance(info, dict) and info.get("key"):
            keys.append(info["key"])
    return keys


def periodic_sweep(conn: Redis, settings: Settings) -> SweepReport | None:
    """One bounded sweep if it is this caller's turn (a worker's maintenance calls this
    every ``maintenance_interval``); None when retention is off or it is not its turn."""
    if settings.retention_days <= 0:
        return None
    turn = f"{settings.redis_prefix}:gc:next"
    if not conn.set(turn, "1", nx=True, ex=settings.gc_interval):
        return None
    records = JobRecords(conn, settings.redis_prefix)
    report = sweep(records, open_storage(settings.storage_url), settings.retention_days, limit=SWEEP_BATCH)
    if report.more:
        conn.delete(turn)  # a backlog: the next maintenance, of any worker, goes on with it
    return report
