"""Security headers: ``nosniff`` and ``Referrer-Policy`` on every answer, a CSP on every page.

The HTML pages (the dashboard, ``/docs``, ``/redoc``) each set a
Content-Security-Policy of their own with :func:`page_policy`: scripts,
styles and connections only from this server, inline scripts only by the
hash of the page's own, no framing (``frame-ancestors 'none'``). Should a
job's label or a server message ever reach a page unescaped, the browser
still runs no script that the server did not ship.

Everything else (JSON, files, streams) gets :data:`API_POLICY`, which lets a
response run and load nothing, should a browser ever render one as a page.
"""

from __future__ import annotations

import base64
import hashlib
import re

from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

REFERRER_POLICY = "no-referrer"
API_POLICY = "default-src 'none'; frame-ancestors 'none'"

PAGE_DIRECTIVES = {
    "default-src": "'self'",
    "script-src": "'self'",
    "style-src": "'self'",
    "img-src": "'self' data:",  # the pages' favicons and Swagger UI's icons are data: URLs
    "connect-src": "'self'",
    "object-src": "'none'",
    "base-uri": "'none'",
    "form-action": "'self'",
    "frame-ancestors": "'none'",
}

_INLINE_SCRIPT = re.compile(r"<script(?![^>]*\ssrc=)[^>]*>(.*?)</script>", re.DOTALL | re.IGNORECASE)


def inline_script_hashes(html: str) -> list[str]:
    """CSP sources (``'sha256-...'``) for the inline ``<script>`` blocks of ``html``."""
    return [
        "'sha256-" + base64.b64encode(hashlib.sha256(body.encode()).digest()).decode() + "'"
        for body in _INLINE_SCRIPT.findall(html)
    ]


def page_policy(html: str, **extra: str) -> str:
    """The CSP of a page: :data:`PAGE_DIRECTIVES`, its inline scripts' hashes, and ``extra``
    directives (``style_src="'self' 'unsafe-inline'"``: underscores for dashes) replacing them."""
    directives = dict(PAGE_DIRECTIVES)
    hashes = inline_script_hashes(html)
    if hashes:
        directives["script-src"] = " ".join([directives["script-src"], *hashes])
    directives.update({name.replace("_", "-"): value for name, value in extra.items()})
    return "; ".join(f"{name} {value}" for name, value in directives.items())


class SecurityHeadersMiddleware:
    """Adds the headers every answer carries; a route's own ``Content-Security-Policy`` wins."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                headers.setdefault("X-Content-Type-Options", "nosniff")
                headers.setdefault("Referrer-Policy", REFERRER_POLICY)
                headers.setdefault("Content-Security-Policy", API_POLICY)
            await send(message)

        await self.app(scope, receive, send_with_headers)
