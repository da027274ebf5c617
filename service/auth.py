"""API keys: a shared secret per station or operator, sent as ``X-API-Key``.

Keys come from ``SELFSAMPLE_API_KEYS``. Comparison is constant-time
(``hmac.compare_digest`` against every configured key, without stopping at a
match), so response timing does not leak how much of a guess was right. A
key's identity elsewhere (idempotency namespaces, logs) is a short hash,
never the key itself.

Without keys the API refuses to start unless ``allow_anonymous`` is set:
the single-machine ``selfsample serve`` sets it and says so at start-up.
"""

from __future__ import annotations

import hashlib
import hmac

from fastapi import HTTPException, Request, Security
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


def require_api_key(request: Request, key: str | None = Security(_scheme)) -> str:
    """Dependency for the /v1 routes; returns the caller's identity."""
    settings = request.app.state.settings
    if not settings.auth_enabled:
        return ANONYMOUS
    if not key or not matches_any(key, settings.api_keys):
        raise HTTPException(
            status_code=401,
            detail=f"missing or invalid API key: send a valid key in the {HEADER} header",
            headers={"WWW-Authenticate": HEADER},
        )
    return key_id(key)
