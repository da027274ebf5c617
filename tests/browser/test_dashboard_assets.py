"""The dashboard is self-contained: served by the API, nothing fetched from elsewhere."""

from __future__ import annotations

from urllib.parse import urlparse

import pytest
from playwright.sync_api import expect

from selfsample.params import MODE_DEFAULTS, JobParams

pytestmark = pytest.mark.slow


def test_params_description_lists_every_job_parameter_with_its_default(dashboard):
    resp = dashboard.client.get("/dashboard/params.json")
    assert resp.status_code == 200
    fields = {f["name"]: f for f in resp.json()["fields"]}
    assert list(fields) == list(JobParams.model_fields)
    for name, info in JobParams.model_fields.items():
        default = info.default.value if hasattr(info.default, "value") else info.default
        assert fields[name]["default"] == default, name
        assert fields[name]["description"] == info.description, name
    assert fields["mode"]["enum"] == ["sharp", "sparse", "denoise"]
    assert fields["k"]["mode_defaults"] == {m.value: d.k for m, d in MODE_DEFAULTS.items()}
    assert fields["points"]["minimum"] == 1


def test_page_and_modules_are_served_and_revalidated(dashboard):
    page = dashboard.client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    for path in ("/static/js/app.js", "/static/vendor/three/three.module.js",
                 "/static/vendor/three/addons/controls/OrbitControls.js", "/static/vendor/three/LICENSE"):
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
    foreign = [u for u in requested if urlparse(u).scheme in ("http", "https", "ws", "wss")
               and urlparse(u).netloc != origin]
    assert foreign == []
