"""A job's progress as Server-Sent Events, read from the job's Redis stream.

Every change to a job record is also appended to a per-job Redis stream
(see :mod:`worker.records`), so the events are ordered and nothing between
two of them is lost, however fast a short job runs through its states. A new
client first gets a ``state`` snapshot of the job as it is, then follows the
stream; a client that reconnects with ``Last-Event-ID`` resumes where it
left off. Events:

* ``state``    the job entered a state (data: id, state, progress, message, attempts)
* ``progress`` training or synthesis moved on (data: id, state, progress)
* ``update``   another field changed, e.g. ``cancel_requested`` (data: id, state, the field)
* ``end``      the job finished (data: the full job resource); the stream then closes
* ``gone``     the job was deleted

Event ids are the Redis stream ids: strictly increasing.
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from typing import cast

import anyio
from redis.asyncio import Redis as AsyncRedis
from sse_starlette import ServerSentEvent

from service.schemas import job_view
from worker.records import JobRecord, JobRecords, JobState
from worker.replies import text

BLOCK_MS = 1000


def _entries(reply: object) -> list[tuple[str, dict[bytes, bytes]]]:
    """A stream's entries, from an XRANGE-style reply of a connection that does not decode."""
    return [(text(entry_id), fields) for entry_id, fields in cast("list[tuple[bytes, dict[bytes, bytes]]]", reply)]


def _end(record: JobRecord, event_id: str | None) -> ServerSentEvent:
    return ServerSentEvent(event="end", id=event_id, data=job_view(record).model_dump_json())


def _gone(job_id: str) -> ServerSentEvent:
    return ServerSentEvent(event="gone", data=json.dumps({"id": job_id, "detail": "the job was deleted"}))


async def job_events(
    records: JobRecords, stream: AsyncRedis, job_id: str, last_event_id: str | None = None
) -> AsyncIterator[ServerSentEvent]:
    key = records.events_key(job_id)
    cursor = last_event_id
    if cursor is None:
        newest = await stream.xrevrange(key, count=1)  # before the snapshot: nothing falls between
        cursor = _entries(newest)[0][0] if newest else "0-0"
        record = await anyio.to_thread.run_sync(records.get, job_id)
        if record is None:
            yield _gone(job_id)
            return
        if record.state.terminal:
            yield _end(record, cursor)
            return
        snapshot = {
            "id": job_id,
            "state": record.state.value,
            "progress": record.progress,
            "message": None,
            "attempts": record.attempts,
        }
        yield ServerSentEvent(event="state", id=cursor, data=json.dumps(snapshot))
    while True:
        answer = await stream.xread({key: cursor}, block=BLOCK_MS, count=100)
        if not answer:
            if not await stream.exists(records.key(job_id)):
                yield _gone(job_id)
                return
            continue
        for cursor, fields in _entries(cast("list[list[object]]", answer)[0][1]):
            kind = text(fields[b"kind"])
            data = json.loads(fields[b"data"])
            if kind == "state" and JobState(data["state"]).terminal:
                record = await anyio.to_thread.run_sync(records.get, job_id)
                yield _end(record, cursor) if record is not None else _gone(job_id)
                return
            if kind == "update":
                data = {"state": data["state"], **data["update"]}
                kind = "progress" if "progress" in data else "update"
            yield ServerSentEvent(event=kind, id=cursor, data=json.dumps({"id": job_id, **data}))
