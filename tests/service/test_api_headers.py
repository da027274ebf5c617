"""Security headers over real HTTP: nosniff everywhere, a strict CSP on every page."""

from __future__ import annotations

import base64
import hashlib
import re

import pytest

PAGES = ["/", "/docs", "/redoc"]


def csp(response) -> dict[str, list[str]]:
    """The Content-Security-Policy header as directive -> sources."""
    policy = {}
    for part in response.headers["content-security-policy"].split(";"):
        name, *sources = part.split()
        policy[name] = sources
    return policy


def inline_scripts(html: str) -> list[str]:
    return re.findall(r"<script(?![^>]*\ssrc=)[^>]*>(.*?)</script>", html, re.DOTALL)


def sha256_source(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"


@pytest.mark.parametrize(
    "path", ["/healthz", "/v1/jobs", "/v1/jobs/nope", "/openapi.json", "/static/js/app.js", *PAGES]
)
def test_every_answer_carries_nosniff_and_no_referrer(api, path):
    with api.client() as c:
        r = c.get(path)
    assert r.status_code in (200, 404), r.text
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["referrer-policy"] == "no-referrer"


def test_api_answers_may_load_nothing_and_never_be_framed(api):
    with api.client() as c:
        for r in (c.get("/v1/jobs"), c.get("/v1/jobs/nope")):
            assert csp(r) == {"default-src": ["'none'"], "frame-ancestors": ["'none'"]}


def test_dashboard_page_runs_only_its_own_scripts_and_its_import_map(api):
    with api.client() as c:
        r = c.get("/")
    policy = csp(r)
    assert policy["default-src"] == ["'self'"] and policy["frame-ancestors"] == ["'none'"]
    assert policy["style-src"] == ["'self'"] and policy["object-src"] == ["'none'"]
    (import_map,) = inline_scripts(r.text)
    assert '"three"' in import_map
    assert policy["script-src"] == ["'self'", sha256_source(import_map)]
    assert not any("unsafe" in s for sources in policy.values() for s in sources)


def test_swagger_ui_page_allows_only_its_start_up_script(api):
    with api.client() as c:
        r = c.get("/docs")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    policy = csp(r)
    (start,) = inline_scripts(r.text)
    assert "SwaggerUIBundle(" in start and "'openapi.json'" in start
    assert policy["script-src"] == ["'self'", sha256_source(start)]
    assert policy["style-src"] == ["'self'"] and policy["frame-ancestors"] == ["'none'"]


def test_redoc_page_allows_inline_styles_and_a_blob_worker_but_no_inline_script(api):
    with api.client() as c:
        r = c.get("/redoc")
    assert r.status_code == 200 and 'spec-url="openapi.json"' in r.text
    policy = csp(r)
    assert inline_scripts(r.text) == [] and policy["script-src"] == ["'self'"]
    assert policy["style-src"] == ["'self'", "'unsafe-inline'"] and policy["worker-src"] == ["blob:"]
    assert policy["frame-ancestors"] == ["'none'"]


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_their_assets_from_this_server(api, page):
    with api.client() as c:
        html = c.get(page).text
        assert "http://" not in html and "https://" not in html  # no CDN, no Google Fonts
        assets = re.findall(r'(?:src|href)="([^"]+)"', html)
        assert assets and all(a.startswith("static/vendor/") for a in assets), assets
        for asset in assets:
            r = c.get("/" + asset)
            assert r.status_code == 200 and int(r.headers["content-length"]) > 100, asset
