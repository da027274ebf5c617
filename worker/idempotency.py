"""Idempotency keys: a retried submission gets the job the first one made.

A station on a flaky link cannot tell a lost request from a lost answer, so
it resends its upload with the same key. The first request binds the key to
its new job id (``SET NX`` with a TTL); a retry finds the binding and gets
that job instead of a second one. Keys are namespaced by owner, so two
stations choosing the same key never collide, and stored as a hash of
owner and key (a key is the client's text; it never becomes a Redis name).
"""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING

from worker.replies import text

if TYPE_CHECKING:
    from worker.records import JobRecords


class IdempotencyKeys:
    """Bindings of (owner, idempotency key) to a job id, under the records' prefix."""

    def __init__(self, records: JobRecords) -> None:
        self.conn = records.conn
        self.prefix = records.prefix

    def _name(self, owner: str, key: str) -> str:
        digest = hashlib.sha256(f"{owner}\0{key}".encode()).hexdigest()
        return f"{self.prefix}:idem:{digest}"

    def claim(self, owner: str, key: str, job_id: str, ttl: int) -> str | None:
        """Bind ``key`` to ``job_id`` for ``ttl`` seconds; returns the job already bound to it, if any."""
        name = self._name(owner, key)
        if self.conn.set(name, job_id, nx=True, ex=ttl):
            return None
        existing = self.conn.get(name)
        return text(existing) if existing is not None else None

    def release(self, owner: str, key: str, job_id: str) -> None:
        """Unbind ``key`` if it still names ``job_id`` (a submission that failed)."""
        name = self._name(owner, key)
        if text(self.conn.get(name) or b"") == job_id:
            self.conn.delete(name)
