"""The dashboard is self-contained: served by the API, nothing fetched from elsewhere."""

from __future__ import annotations

import re
from urllib.parse import urlparse

import pytest
from playwright.sync_api import expect

from selfsample.params import MODE_DEFAULTS
from tests.browser.conftest import watch_csp
from worker.request import JobRequest

pytestmark = pytest.mark.slow


def test_params_description_lists_every_job_parameter_with_its_default(dashboard):
    resp = dashboard.client.get("/dashboard/params.json")
    assert resp.status_code == 200
    fields = {f["name"]: f for f in resp.json()["fields"]}
    assert list(fields) == list(JobRequest.model_fields)  # the engine's and the service's, as the API takes them
    for name, info in JobRequest.model_fields.items():
        default = info.default.value if hasattr(info.default, "value") else info.default
        assert fields[name]["default"] == default, name
        assert fields[name]["description"] == info.description, name
    assert fields["mode"]["enum"] == ["sharp", "sparse", "denoise"]
    assert fields["k"]["mode_defaults"] == {m.value: d.k for m, d in MODE_DEFAULTS.items()}
    assert fields["points"]["minimum"] == 1


def test_page_and_modules_are_served_and_revalidated(dashboard):
    page = dashboard.client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    for path in (
        "/static/js/app.js",
        "/static/vendor/three/three.module.js",
        "/static/vendor/three/addons/controls/OrbitControls.js",
        "/static/vendor/three/LICENSE",
    ):
        resp = dashboard.client.get(path)
        assert resp.status_code == 200, path
        assert resp.headers["cache-control"] == "no-cache", path


def test_dashboard_requests_nothing_outside_the_service(page, dashboard, succeeded_job):
    origin = urlparse(dashboard.url).netloc
    requested: list[str] = []
    page.on("request", lambda r: requested.append(r.url))
    page.goto(dashboard.url)
    expect(page.locator("#jobs-table")).to_be_visible()
    page.goto(dashboard.url + "#/new")
    expect(page.locator("#submit-form[data-ready='1']")).to_be_attached()
    page.goto(dashboard.url + f"#/jobs/{succeeded_job['id']}")
    expect(page.locator("#viewer-result[data-loaded='1']")).to_be_attached(timeout=60_000)
    assert any(u.endswith("/static/vendor/three/three.module.js") for u in requested)
    foreign = [
        u for u in requested if urlparse(u).scheme in ("http", "https", "ws", "wss") and urlparse(u).netloc != origin
    ]
    assert foreign == []


def test_dashboard_works_under_its_content_security_policy(page, dashboard, succeeded_job):
    """The ``page`` fixture fails the test on any CSP violation; this walks every view."""
    answer = page.goto(dashboard.url)
    policy = answer.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "frame-ancestors 'none'" in policy and "unsafe" not in policy
    assert answer.headers["x-content-type-options"] == "nosniff"
    row = page.locator(f"tr.job-row[data-job-id='{succeeded_job['id']}']")
    expect(row).to_be_visible()
    fill = row.locator(".progress-fill")  # its width is set through CSSOM, which the CSP allows
    expect(fill).to_have_attribute("style", re.compile(r"width: \d+%"))
    assert fill.evaluate("e => e.getBoundingClientRect().width") > 0
    page.goto(dashboard.url + "#/new")
    expect(page.locator("#submit-form[data-ready='1']")).to_be_attached()
    page.goto(dashboard.url + f"#/jobs/{succeeded_job['id']}")
    expect(page.locator("#viewer-result[data-loaded='1']")).to_be_attached(timeout=60_000)
    expect(page.locator("#training-chart")).to_be_visible()


def test_dashboard_csp_blocks_inline_code_and_the_tests_would_see_it(browser, dashboard):
    context = browser.new_context()
    pg = context.new_page()
    violations = watch_csp(pg)
    pg.goto(dashboard.url)
    pg.evaluate("""() => {
        document.body.setAttribute("style", "background: red");
        const s = document.createElement("script");
        s.textContent = "window.injected = true";
        document.body.append(s);
    }""")
    expect(pg.locator("body")).to_have_attribute("style", "background: red")
    pg.wait_for_timeout(200)
    injected = pg.evaluate("window.injected === true")
    background = pg.evaluate("getComputedStyle(document.body).backgroundColor")
    context.close()
    assert injected is False and background != "rgb(255, 0, 0)"
    assert any("style-src" in v for v in violations) and any("script-src" in v for v in violations), violations
