"""A real dashboard in a real browser: Debian's headless Chromium driven by Playwright.

The stack under the page is the real one, from the shared fixtures: a
redis-server on a free port, ``rq worker`` processes, and ``create_app``
served by uvicorn over loopback HTTP. Playwright is used as a driver only
(``pip install playwright``; never ``playwright install``): it launches the
system's ``/usr/bin/chromium``.

Without Chromium the browser tests are skipped with the reason, except under
CI (``CI=true``) or ``SELFSAMPLE_REQUIRE_BROWSER=1``, where a missing
browser is a failure: the dashboard must be tested there.
"""

from __future__ import annotations

import io
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import pytest

from harness.api import LiveAPI, serve_app, stop_app, wait_for_state
from harness.jobs import TINY_JOB
from harness.shapes import write_cube

API_KEY = "test-key"

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # WebGL without a GPU: SwiftShader, the software renderer Chromium ships
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]


def chromium_path() -> str | None:
    for candidate in (os.environ.get("SELFSAMPLE_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium")):
        if candidate and Path(candidate).is_file():
            return candidate
    return None


def _browser_required() -> bool:
    return os.environ.get("CI", "").lower() == "true" or os.environ.get("SELFSAMPLE_REQUIRE_BROWSER") == "1"


@pytest.fixture(scope="session")
def browser():
    exe = chromium_path()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    missing = (
        "the playwright package" if sync_playwright is None else "Chromium (/usr/bin/chromium)" if exe is None else None
    )
    if missing:
        if _browser_required():
            pytest.fail(f"browser tests need {missing}: apt-get install chromium; pip install playwright")
        pytest.skip(f"browser tests need {missing}")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        yield b
        b.close()


@dataclass
class Dashboard:
    """The service, a worker, and an API client with the test key."""

    api: LiveAPI
    client: httpx.Client
    scans: Path
    submitted: list[str] = field(default_factory=list)

    @property
    def url(self) -> str:
        return self.api.url + "/"

    def submit(self, scan: Path, **params: str) -> dict:
        """A job submitted over HTTP (not through the page), for tests about other pages."""
        with open(scan, "rb") as f:
            resp = self.client.post("/v1/jobs", files={"file": (scan.name, f)}, data={**TINY_JOB, **params})
        assert resp.status_code == 202, resp.text
        job = resp.json()
        self.submitted.append(job["id"])
        return job

    def wait(self, job_id: str, states=frozenset({"succeeded", "failed", "canceled"}), timeout: float = 300) -> dict:
        return wait_for_state(self.client, job_id, set(states), timeout)


@pytest.fixture(scope="module")
def dashboard(service_settings, workers, tmp_path_factory) -> Iterator[Dashboard]:
    workers.start()
    live = serve_app(service_settings)
    scans = tmp_path_factory.mktemp("scans")
    with live.client(API_KEY) as client:
        yield Dashboard(live, client, scans)
    stop_app(live)


@pytest.fixture(scope="module")
def cube_scan(dashboard) -> Path:
    return write_cube(dashboard.scans / "cube.ply", 2000)


@pytest.fixture(scope="module")
def succeeded_job(dashboard, cube_scan) -> dict:
    """One small job trained to the end, shared by the tests that inspect a finished job."""
    job = dashboard.submit(cube_scan, label="browser-fixture")
    done = dashboard.wait(job["id"])
    assert done["state"] == "succeeded", done
    return done


class PageErrors(list):
    """Uncaught errors in the page's scripts: any of them fails the test."""


# Chromium reports each thing the page's Content-Security-Policy blocked as a
# console error ("Refused to load ... because it violates ..."); the event
# listener catches the rest (a blocked style attribute, worker, eval).
REPORT_CSP_VIOLATIONS = """
document.addEventListener("securitypolicyviolation", (e) =>
  console.error(`CSP violation: ${e.violatedDirective} blocked ${e.blockedURI || "inline"}`));
"""


def watch_csp(pg) -> list[str]:
    """The page's Content-Security-Policy violations, as they happen (call before goto)."""
    violations: list[str] = []
    pg.add_init_script(REPORT_CSP_VIOLATIONS)
    pg.on(
        "console",
        lambda m: (
            m.type == "error"
            and ("Content Security Policy" in m.text or "CSP violation" in m.text)
            and violations.append(m.text)
        ),
    )
    return violations


@pytest.fixture
def page(browser, dashboard):
    """A fresh tab that already holds the API key, the way an operator's session would.

    The test fails on an uncaught script error, or on anything the page's CSP blocked.
    """
    context = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)
    context.add_init_script(f"sessionStorage.setItem('selfsample.apiKey', {API_KEY!r});")
    pg = context.new_page()
    errors = PageErrors()
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.errors = errors
    violations = watch_csp(pg)
    yield pg
    context.close()
    assert not errors, f"uncaught errors in the dashboard's scripts: {errors}"
    assert not violations, f"the dashboard broke its Content-Security-Policy: {violations}"


@pytest.fixture
def anonymous_page(browser, dashboard):
    """A fresh tab with no API key yet."""
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    pg = context.new_page()
    yield pg
    context.close()


def image_of(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)


def pixel_spread(png: bytes) -> float:
    """Standard deviation of the pixel values: ~0 for a blank (single-colour) region."""
    return float(image_of(png).std())
