"""Job records in Redis: the service's memory of every job, apart from RQ's.

RQ forgets a job once its result TTL passes; a station's job list and an
operator's history must not. So each job has its own hash, written by the
API (creation, cancel requests) and by the worker (state, progress, result),
that stays until the job is deleted (or expired by :mod:`worker.retention`),
plus sorted sets that index jobs by creation time, one for all jobs, one per
state and one per owner (the submitting key's id), so a caller's list is
newest-first and filterable without scanning anyone else's jobs.

Every hash field holds JSON. State changes go through :meth:`JobRecords.transition`,
a WATCH/MULTI transaction that only moves a job along allowed edges, so a
late progress write from a worker can never revive a canceled job, and no
write ever recreates a deleted one (``seq`` counts writes, for SSE).

Beside the records, under the same prefix, live the per-owner active-job
slots (:mod:`worker.slots`) and the idempotency keys (:mod:`worker.idempotency`).
"""

from __future__ import annotations

import builtins
import json
import time
from collections.abc import Iterable
from enum import Enum
from typing import Any

from pydantic import BaseModel, Field
from redis import Redis
from redis.client import Pipeline
from redis.exceptions import WatchError
from redis.typing import EncodableT, FieldT

from worker.replies import members, scored, text
from worker.slots import slots_key


class JobState(str, Enum):
    queued = "queued"
    preparing = "preparing"
    training = "training"
    synthesising = "synthesising"
    succeeded = "succeeded"
    failed = "failed"
    canceled = "canceled"

    @property
    def terminal(self) -> bool:
        return self in TERMINAL_STATES

    @property
    def running(self) -> bool:
        return self in RUNNING_STATES


TERMINAL_STATES = frozenset({JobState.succeeded, JobState.failed, JobState.canceled})
RUNNING_STATES = frozenset({JobState.preparing, JobState.training, JobState.synthesising})
ACTIVE_STATES = frozenset(JobState) - TERMINAL_STATES

MAX_LOG_ENTRIES = 50


class JobRecord(BaseModel):
    """What the service remembers of one job."""

    id: str
    state: JobState
    created_at: float
    updated_at: float
    started_at: float | None = None
    finished_at: float | None = None
    label: str | None = None
    params: dict[str, Any] = Field(default_factory=dict)
    resolved_params: dict[str, Any] | None = Field(
        None,
        description="params with every per-mode default filled in, once, at submission: what the worker "
        "runs (None on records made before it was stored: the worker uses params)",
    )
    input: dict[str, Any] = Field(default_factory=dict)
    progress: dict[str, Any] | None = None
    result: dict[str, Any] | None = None
    error: str | None = None
    cancel_requested: bool = False
    attempts: int = 0
    worker: str | None = None
    resumed_from: int | None = None
    webhook: dict[str, Any] | None = Field(None, description="the completion webhook's tries (see worker.webhooks)")
    fingerprint: str | None = None
    owner: str | None = Field(None, description="the submitting API key's id (see service.auth.key_id)")
    log: list[dict[str, Any]] = Field(default_factory=list)
    seq: int = 0


EVENTS_MAXLEN = 1000
"""Entries kept in a job's event stream (a reconnecting client resumes within these)."""

FINISHED_EVENTS_TTL = 24 * 3600
"""Seconds a finished job's event stream is kept (the record itself stays)."""

# HSET only while the hash exists, count the write, and append it to the job's
# event stream with the state it happened in: a worker's progress write after
# DELETE must not leave a half record behind.
#
# KEYS[1]  the job's hash (JobRecords.key)
# KEYS[2]  the job's event stream (JobRecords.events_key)
# ARGV[1]  the stream's approximate MAXLEN (EVENTS_MAXLEN)
# ARGV[2]  the changed fields as one JSON object: the ``update`` event's payload
# ARGV[3..] field, JSON value, field, JSON value, ...: what HSET writes
#
# Returns the record's new ``seq``, or 0 when the job is gone (nothing written).
_UPDATE_EXISTING = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
redis.call('HSET', KEYS[1], unpack(ARGV, 3))
local seq = redis.call('HINCRBY', KEYS[1], 'seq', 1)
local state = redis.call('HGET', KEYS[1], 'state')
redis.call('XADD', KEYS[2], 'MAXLEN', '~', ARGV[1], '*', 'kind', 'update',
           'data', '{"state":' .. state .. ',"update":' .. ARGV[2] .. '}')
return seq
"""


def _encode(fields: dict[str, Any]) -> dict[FieldT, EncodableT]:
    return {k: json.dumps(v) for k, v in fields.items()}


class JobRecords:
    """Reads and writes job records under one key prefix."""

    def __init__(self, conn: Redis, prefix: str = "selfsample") -> None:
        self.conn = conn
        self.prefix = prefix
        self._update_existing = conn.register_script(_UPDATE_EXISTING)

    # -- keys ---------------------------------------------------------------

    def key(self, job_id: str) -> str:
        return f"{self.prefix}:job:{job_id}"

    @property
    def index_key(self) -> str:
        return f"{self.prefix}:jobs"

    def state_key(self, state: JobState) -> str:
        return f"{self.prefix}:jobs:state:{state.value}"

    def owner_key(self, owner: str) -> str:
        """The jobs one owner (an API key's id, or ``anonymous``) created."""
        return f"{self.prefix}:jobs:owner:{owner}"

    def events_key(self, job_id: str) -> str:
        """A Redis stream of the job's changes, in order: what the SSE endpoint follows."""
        return f"{self.prefix}:job:{job_id}:events"

    # -- create / read ------------------------------------------------------

    def create(
        self,
        job_id: str,
        *,
        params: dict[str, Any],
        input: dict[str, Any],
        resolved_params: dict[str, Any] | None = None,
        label: str | None = None,
        fingerprint: str | None = None,
        owner: str | None = None,
    ) -> JobRecord:
        now = time.time()
        record = JobRecord(
            id=job_id,
            state=JobState.queued,
            created_at=now,
            updated_at=now,
            label=label,
            params=params,
            resolved_params=resolved_params,
            input=input,
            fingerprint=fingerprint,
            owner=owner,
            log=[{"at": now, "state": "queued", "message": "submitted"}],
        )
        with self.conn.pipeline() as pipe:
            pipe.hset(self.key(job_id), mapping=_encode(record.model_dump(mode="json")))
            pipe.zadd(self.index_key, {job_id: now})
            pipe.zadd(self.state_key(JobState.queued), {job_id: now})
            if owner is not None:
                pipe.zadd(self.owner_key(owner), {job_id: now})
            self._add_event(pipe, job_id, "state", {"state": "queued", "message": "submitted"})
            pipe.execute()
        return record

    def get(self, job_id: str) -> JobRecord | None:
        raw = self.conn.hgetall(self.key(job_id))
        if not raw:
            return None
        return _decode(raw)

    def exists(self, job_id: str) -> bool:
        return bool(self.conn.exists(self.key(job_id)))

    def seq(self, job_id: str) -> int | None:
        raw = self.conn.hget(self.key(job_id), "seq")
        return None if raw is None else int(raw)

    def list(
        self,
        states: Iterable[JobState] | None = None,
        offset: int = 0,
        limit: int = 50,
        owner: str | None = None,
    ) -> tuple[list[JobRecord], int]:
        """Newest first; returns one page and the total number that match.

        ``owner`` narrows the list to one owner's jobs (None: everyone's).
        """
        index = self._list_index(sorted(set(states or ()), key=lambda s: s.value), owner)
        total = int(self.conn.zcard(index))
        ids = members(self.conn.zrevrange(index, offset, offset + limit - 1)) if limit > 0 else []
        records = [r for r in (self.get(i) for i in ids) if r is not None]
        return records, total

    def _list_index(self, wanted: builtins.list[JobState], owner: str | None) -> str:
        """The sorted set holding exactly the jobs asked for: an index itself, or a
        short-lived union (several states) and intersection (one owner's) of them."""
        if not wanted:
            return self.index_key if owner is None else self.owner_key(owner)
        if owner is None and len(wanted) == 1:
            return self.state_key(wanted[0])
        index = f"{self.prefix}:tmp:list:{owner or '*'}:{'+'.join(s.value for s in wanted)}"
        with self.conn.pipeline() as pipe:  # MULTI: a concurrent twin computes the same set
            if len(wanted) == 1:
                by_state = self.state_key(wanted[0])
            else:
                pipe.zunionstore(index, [self.state_key(s) for s in wanted], aggregate="MAX")
                by_state = index
            if owner is not None:
                pipe.zinterstore(index, [by_state, self.owner_key(owner)], aggregate="MAX")
            pipe.expire(index, 5)
            pipe.execute()
        return index

    def index_owners(self, batch: int = 1000) -> int:
        """Add every job to its owner's index, once per Redis (records from before
        that index existed); returns how many were looked at. Idempotent and safe
        to run from several API processes at once."""
        done = f"{self.prefix}:jobs:owner-index"
        if self.conn.exists(done):
            return 0
        seen = 0
        start = 0
        while ids_scores := scored(self.conn.zrange(self.index_key, start, start + batch - 1, withscores=True)):
            start += len(ids_scores)
            with self.conn.pipeline(transaction=False) as pipe:
                for job_id, _ in ids_scores:
                    pipe.hget(self.key(job_id), "owner")
                owners = pipe.execute()
            with self.conn.pipeline(transaction=False) as pipe:
                for (job_id, created), owner in zip(ids_scores, owners, strict=True):
                    if owner is not None and json.loads(owner) is not None:
                        pipe.zadd(self.owner_key(json.loads(owner)), {job_id: created})
                pipe.execute()
            seen += len(ids_scores)
        self.conn.set(done, "1")
        return seen

    def count_by_state(self) -> dict[str, int]:
        with self.conn.pipeline() as pipe:
            for state in JobState:
                pipe.zcard(self.state_key(state))
            counts = pipe.execute()
        return {state.value: int(n) for state, n in zip(JobState, counts, strict=True)}

    # -- writes -------------------------------------------------------------

    def update(self, job_id: str, **fields: Any) -> bool:
        """Set fields of an existing record (never creates one); False if it is gone."""
        event = json.dumps(fields)
        fields["updated_at"] = time.time()
        args: list[str | int] = [EVENTS_MAXLEN, event]
        for k, v in fields.items():
            args += [k, json.dumps(v)]
        keys = [self.key(job_id), self.events_key(job_id)]
        return bool(self._update_existing(keys=keys, args=args))

    def transition(
        self,
        job_id: str,
        to: JobState,
        *,
        allowed_from: Iterable[JobState],
        message: str | None = None,
        **fields: Any,
    ) -> JobRecord | None:
        """Move a job to ``to`` if its current state is in ``allowed_from``.

        Returns the updated record, or None when the job is gone or in a
        state that may not move to ``to`` (for example already canceled).
        """
        allowed = set(allowed_from)
        key = self.key(job_id)
        while True:
            with self.conn.pipeline() as pipe:
                try:
                    pipe.watch(key)
                    raw = pipe.hgetall(key)
                    if not raw:
                        return None
                    record = _decode(raw)
                    if record.state not in allowed:
                        return None
                    now = time.time()
                    log = (record.log + [{"at": now, "state": to.value, "message": message}])[-MAX_LOG_ENTRIES:]
                    updates = {"state": to.value, "updated_at": now, "log": log, **fields}
                    if to.terminal and "finished_at" not in fields:
                        updates["finished_at"] = now
                    pipe.multi()
                    pipe.hset(key, mapping=_encode(updates))
                    pipe.hincrby(key, "seq", 1)
                    if record.state != to:
                        pipe.zrem(self.state_key(record.state), job_id)
                        pipe.zadd(self.state_key(to), {job_id: record.created_at})
                    event = {
                        "state": to.value,
                        "message": message,
                        "progress": fields.get("progress", record.progress),
                        "attempts": fields.get("attempts", record.attempts),
                    }
                    self._add_event(pipe, job_id, "state", event)
                    if to.terminal:
                        pipe.expire(self.events_key(job_id), FINISHED_EVENTS_TTL)
                    pipe.execute()
                except WatchError:
                    continue
            return record.model_copy(update={**updates, "state": to, "seq": record.seq + 1})

    def request_cancel(self, job_id: str) -> bool:
        return self.update(job_id, cancel_requested=True)

    def cancel_requested(self, job_id: str) -> bool:
        raw = self.conn.hget(self.key(job_id), "cancel_requested")
        return raw is not None and json.loads(raw) is True

    def _add_event(self, pipe: Pipeline, job_id: str, kind: str, data: dict[str, Any]) -> None:
        pipe.xadd(
            self.events_key(job_id),
            {"kind": kind, "data": json.dumps(data)},
            maxlen=EVENTS_MAXLEN,
            approximate=True,
        )

    def delete(self, job_id: str) -> None:
        owner = self.conn.hget(self.key(job_id), "owner")
        with self.conn.pipeline() as pipe:
            if owner is not None and json.loads(owner) is not None:
                pipe.zrem(slots_key(self.prefix, json.loads(owner)), job_id)  # worker.slots
                pipe.zrem(self.owner_key(json.loads(owner)), job_id)
            pipe.delete(self.key(job_id), self.events_key(job_id))
            pipe.zrem(self.index_key, job_id)
            for state in JobState:
                pipe.zrem(self.state_key(state), job_id)
            pipe.execute()


def _decode(raw: dict[bytes | str, bytes | str]) -> JobRecord:
    return JobRecord(**{text(k): json.loads(v) for k, v in raw.items()})
