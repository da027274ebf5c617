"""``/docs`` and ``/redoc`` render on a network with no internet, under their CSP."""

from __future__ import annotations

from urllib.parse import urlparse

import pytest
from playwright.sync_api import expect

from harness.api import serve_app, stop_app
from tests.browser.conftest import watch_csp

pytestmark = pytest.mark.slow

LOOPBACK = {"127.0.0.1", "localhost", "::1"}


@pytest.fixture(scope="module")
def docs_api(service_settings):
    live = serve_app(service_settings)
    yield live
    stop_app(live)


@pytest.fixture(scope="module")
def operation_ids(docs_api) -> list[str]:
    with docs_api.client(key=None) as c:
        paths = c.get("/openapi.json").json()["paths"]
    return [op["operationId"] for ops in paths.values() for op in ops.values()]


@pytest.fixture
def offline_page(browser):
    """A tab whose every request off this machine is aborted (and recorded), like a site network's."""
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    foreign: list[str] = []

    def only_loopback(route):
        url = urlparse(route.request.url)
        if url.scheme in ("http", "https", "ws", "wss") and url.hostname not in LOOPBACK:
            foreign.append(route.request.url)
            route.abort()
        else:
            route.continue_()

    context.route("**/*", only_loopback)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    violations = watch_csp(pg)
    pg.blocked_on_purpose = []  # URLs the test expects the CSP to stop
    yield pg
    context.close()
    assert not foreign, f"the page asked for files outside the service: {foreign}"
    assert not errors, f"uncaught errors in the page's scripts: {errors}"
    unexpected = [v for v in violations if not any(url in v for url in pg.blocked_on_purpose)]
    assert not unexpected, f"the page broke its Content-Security-Policy: {unexpected}"


def test_swagger_ui_renders_every_operation_offline(offline_page, docs_api, operation_ids):
    page = offline_page
    page.goto(docs_api.url + "/docs")
    expect(page.locator(".opblock").first).to_be_visible(timeout=30_000)
    # one block per operation and tag (an operation with two tags shows twice)
    ids = page.locator(".opblock").evaluate_all("blocks => blocks.map(b => b.id)")
    assert {i.split("-", 2)[2] for i in ids} == set(operation_ids)
    expect(page.locator(".opblock-summary-path", has_text="/v1/jobs/{job_id}/result")).to_be_visible()
    expect(page.locator("section.models")).to_contain_text("Problem")
    assert "Swagger UI" not in page.title() and "API docs" in page.title()


def test_swagger_ui_try_it_out_reaches_the_api_under_its_csp(offline_page, docs_api):
    page = offline_page
    page.goto(docs_api.url + "/docs")
    health = page.locator(".opblock", has=page.locator(".opblock-summary-path", has_text="/healthz"))
    health.locator(".opblock-summary").click()
    health.get_by_role("button", name="Try it out").click()
    health.get_by_role("button", name="Execute").click()
    expect(health.locator(".live-responses-table tr.response .response-col_status").first).to_have_text(
        "200", timeout=15_000
    )
    expect(health.locator(".live-responses-table")).to_contain_text('"status": "ok"')


def test_redoc_renders_every_operation_offline(offline_page, docs_api, operation_ids):
    page = offline_page
    # ReDoc's side menu always shows Redocly's logo from their CDN (and hides it when it
    # fails to load): the page's img-src stops it before any request leaves the machine
    page.blocked_on_purpose.append("https://cdn.redoc.ly/redoc/logo-mini.svg")
    page.goto(docs_api.url + "/redoc")
    sections = page.locator("[data-section-id*='operation/']")
    expect(sections.first).to_be_attached(timeout=30_000)
    ids = sections.evaluate_all("s => s.map(e => e.dataset.sectionId)")
    assert {i.rsplit("operation/", 1)[1] for i in ids} == set(operation_ids)
    expect(page.locator("h2", has_text="Create Job").first).to_be_visible()
    assert "API reference" in page.title()
