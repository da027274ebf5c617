"""``/docs`` (Swagger UI) and ``/redoc`` (ReDoc), from files this server ships.

FastAPI's own pages load both from a CDN, so on a site network with no
internet they are blank. These are FastAPI's pages (``get_swagger_ui_html``
and ``get_redoc_html``, its documented way to self-host them) pointed at
``service/static/vendor`` (served by the dashboard's ``/static`` mount),
without Google Fonts. URLs are relative, like the dashboard's, so the pages
also work behind a path prefix.

Each page carries its own Content-Security-Policy: Swagger UI's inline
start-up script is allowed by its hash; ReDoc styles itself with inline
``<style>`` and runs its search in a ``blob:`` worker, so its page allows
those two and nothing more.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse

from service.security_headers import page_policy

SWAGGER = "static/vendor/swagger-ui/"
REDOC = "static/vendor/redoc/"
OPENAPI_URL = "openapi.json"  # relative to /docs and /redoc, like the dashboard's link


def _page(html: HTMLResponse, **csp: str) -> tuple[bytes, dict[str, str]]:
    body = bytes(html.body)
    return body, {"Content-Security-Policy": page_policy(body.decode(), **csp), "Cache-Control": "no-cache"}


def swagger_page(title: str) -> tuple[bytes, dict[str, str]]:
    """Swagger UI's page and headers (the page never changes, so this runs once)."""
    html = get_swagger_ui_html(
        openapi_url=OPENAPI_URL,
        title=f"{title} · API docs",
        swagger_js_url=SWAGGER + "swagger-ui-bundle.js",
        swagger_css_url=SWAGGER + "swagger-ui.css",
        swagger_favicon_url=SWAGGER + "favicon-32x32.png",
    )
    return _page(html)


def redoc_page(title: str) -> tuple[bytes, dict[str, str]]:
    """ReDoc's page and headers."""
    html = get_redoc_html(
        openapi_url=OPENAPI_URL,
        title=f"{title} · API reference",
        redoc_js_url=REDOC + "redoc.standalone.js",
        redoc_favicon_url=SWAGGER + "favicon-32x32.png",
        with_google_fonts=False,
    )
    return _page(html, style_src="'self' 'unsafe-inline'", worker_src="blob:")


def mount_api_docs(app: FastAPI) -> None:
    """``/docs`` and ``/redoc`` on ``app`` (create it with ``docs_url=None, redoc_url=None``)."""
    swagger = swagger_page(app.title)
    redoc = redoc_page(app.title)

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return HTMLResponse(swagger[0], headers=swagger[1])

    @app.get("/redoc", include_in_schema=False)
    def redoc_ui() -> HTMLResponse:
        return HTMLResponse(redoc[0], headers=redoc[1])
