"""Per-owner active-job slots: how many jobs one API key may have queued or running.

One station (or a leaked key) must not fill the queue for everyone, so each
owner has a sorted set of the job ids it was admitted for, scored by
admission time. Admission is one Lua script (atomic, so concurrent uploads
cannot overshoot the limit); nothing else has to keep the set in step with
the jobs: finished or deleted jobs are dropped from it as admission meets
them, and :meth:`worker.records.JobRecords.delete` removes a deleted job's
member at once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from worker.records import JobRecords

SLOT_CREATION_GRACE = 300
"""Seconds an admitted job may take to get its record before its slot is given back."""

# Admit one more active job for an owner if it has fewer than the limit.
#
# KEYS[1]  the owner's slot set (:func:`slots_key`): job id -> admission time (s)
# ARGV[1]  the limit: most jobs the owner may have queued or running
# ARGV[2]  the job id asking for a slot
# ARGV[3]  the record key prefix (``<prefix>:job:``): ARGV[3] .. id is a job's hash
# ARGV[4]  the creation grace (s): how long a member without a record yet (a
#          submission still storing its scan) still counts
#
# Returns 1 when the job was admitted (and added to the set), 0 when the owner
# is at its limit. A member whose record is finished, or that has had no
# record for longer than the grace (deleted, or a submission that died), is
# removed on the way.
_RESERVE_SLOT = """
local now = tonumber(redis.call('TIME')[1])
local active = 0
local members = redis.call('ZRANGE', KEYS[1], 0, -1, 'WITHSCORES')
for i = 1, #members, 2 do
  local id, since = members[i], tonumber(members[i + 1])
  -- record fields hold JSON, so a state is a quoted string
  local state = redis.call('HGET', ARGV[3] .. id, 'state')
  local finished = state == '"succeeded"' or state == '"failed"' or state == '"canceled"'
  if finished or (not state and now - since > tonumber(ARGV[4])) then
    redis.call('ZREM', KEYS[1], id)
  else
    active = active + 1
  end
end
if active >= tonumber(ARGV[1]) then return 0 end
redis.call('ZADD', KEYS[1], now, ARGV[2])
return 1
"""


def slots_key(prefix: str, owner: str) -> str:
    """The sorted set of ``owner``'s admitted jobs."""
    return f"{prefix}:active:{owner}"


class Slots:
    """The active-job slots of every owner, next to the job records they count."""

    def __init__(self, records: JobRecords) -> None:
        self.conn = records.conn
        self.prefix = records.prefix
        self._record_prefix = records.key("")
        self._reserve = records.conn.register_script(_RESERVE_SLOT)

    def reserve(self, owner: str, job_id: str, limit: int) -> bool:
        """Count ``job_id`` against ``owner``'s active jobs if fewer than ``limit`` are
        queued or running (atomic, so concurrent uploads cannot overshoot)."""
        args: list[str | int] = [limit, job_id, self._record_prefix, SLOT_CREATION_GRACE]
        return bool(self._reserve(keys=[slots_key(self.prefix, owner)], args=args))

    def release(self, owner: str, job_id: str) -> None:
        """Give back a slot whose job was never created."""
        self.conn.zrem(slots_key(self.prefix, owner), job_id)
