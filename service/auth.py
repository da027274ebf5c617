"""API keys: a shared secret per station or operator, sent as ``X-API-Key``.

Keys come from ``SELFSAMPLE_API_KEYS``. Comparison is constant-time
(``hmac.compare_digest`` against every configured key, without stopping at a
match), so response timing does not leak how much of a guess was right. A
key's identity elsewhere (idempotency namespaces, logs) is a short hash,
never the key itself.

Keys in ``SELFSAMPLE_ADMIN_KEYS`` are valid too, and make their caller an
operator: one that sees and manages every key's jobs (see
:mod:`service.tenancy`); every other key sees only the jobs it created.

Without keys the API refuses to start unless ``allow_anonymous`` is set:
the single-machine ``selfsample serve`` sets it and says so at start-up.
Then every caller is ``anonymous``, and sees every job.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, HTTPException, Request, Security
from fastapi.security import APIKeyHeader

HEADER = "X-API-Key"
ANONYMOUS = "anonymous"

_scheme = APIKeyHeader(name=HEADER, auto_error=False, description="one of SELFSAMPLE_API_KEYS")


def key_id(key: str) -> str:
    """A stable, non-secret name for a key."""
    return "key-" + hashlib.sha256(key.encode()).hexdigest()[:12]


def matches_any(candidate: str, keys: list[str]) -> bool:
    """Constant-time membership: every key is compared, whatever matched."""
    found = False
    given = candidate.encode()
    for key in keys:
        found |= hmac.compare_digest(given, key.encode())
    return found


@dataclass(frozen=True)
class Caller:
    """Who sent a request: the key's id (never the key), and whether it is an operator's."""

    id: str
    admin: bool = False

    @property
    def sees_all(self) -> bool:
        """Operators, and everyone on a server without keys, see every job."""
        return self.admin or self.id == ANONYMOUS


ApiKeyHeader = Annotated[str | None, Security(_scheme)]
"""The ``X-API-Key`` header's value (None when absent), documented as the API's security scheme."""


async def require_caller(request: Request, key: ApiKeyHeader) -> Caller:
    """Dependency for the /v1 routes: the caller, or 401. ``async`` though it awaits nothing:
    FastAPI runs a plain ``def`` dependency in its thread pool, a hop per request that
    costs more than the key check itself."""
    settings = request.app.state.settings
    if not settings.auth_enabled:
        return Caller(ANONYMOUS)
    # both lists are always compared in full: timing says nothing about which matched
    presented = key or ""
    admin = bool(presented) and matches_any(presented, settings.admin_keys)
    valid = bool(presented) and matches_any(presented, settings.api_keys)
    if not (admin or valid):
        raise HTTPException(
            status_code=401,
            detail=f"missing or invalid API key: send a valid key in the {HEADER} header",
            headers={"WWW-Authenticate": HEADER},
        )
    return Caller(key_id(presented), admin=admin)


CallerDep = Annotated[Caller, Depends(require_caller)]
"""A route parameter that receives the :class:`Caller` (401 before the route runs without a valid key)."""


async def require_api_key(caller: CallerDep) -> str:
    """The caller's identity alone (idempotency namespaces, per-key limits, job owners)."""
    return caller.id
