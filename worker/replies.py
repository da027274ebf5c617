"""Redis replies as the plain values the job records hold.

redis-py types a reply as every type its command can return (bytes or str,
by ``decode_responses``; pairs or members, by ``withscores``), so the
modules that read Redis convert here, once, to what they asked for.
"""

from __future__ import annotations

from typing import cast


def text(value: object) -> str:
    """One reply value as text, whichever way the connection decodes."""
    return value.decode() if isinstance(value, bytes) else str(value)


def members(reply: object) -> list[str]:
    """A sorted set's members, from a ZRANGE-style reply without scores."""
    return [text(member) for member in cast("list[bytes | str]", reply)]


def scored(reply: object) -> list[tuple[str, float]]:
    """A sorted set's members and scores, from a ZRANGE-style reply ``withscores``."""
    return [(text(member), float(score)) for member, score in cast("list[tuple[bytes | str, float]]", reply)]
