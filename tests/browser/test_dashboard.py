"""The operators' dashboard, end to end in headless Chromium against the live service."""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pytest
from playwright.sync_api import expect

from harness.jobs import LONG_JOB, TINY_JOB
from selfsample.io import read_scan
from tests.browser.conftest import API_KEY, image_of, pixel_spread

pytestmark = pytest.mark.slow

JOB_TIMEOUT_MS = 300_000
"""A tiny job trains in seconds, but two shared cores under a full test run are slow."""

# the form fields the tests fill in; mode stays at its default
FORM_PARAMS = {k: v for k, v in TINY_JOB.items() if k != "mode"}


def open_form(page, dashboard):
    page.goto(dashboard.url + "#/new")
    expect(page.locator("#submit-form[data-ready='1']")).to_be_attached()
    page.locator("details.advanced > summary").click()


def fill_params(page, params: dict[str, str]) -> None:
    for name, value in params.items():
        field = page.locator(f"#param-{name}")
        if field.evaluate("el => el.tagName") == "SELECT":
            field.select_option(value)
        else:
            field.fill(value)


def job_count(dashboard) -> int:
    return dashboard.client.get("/v1/jobs", params={"limit": 1}).json()["total"]


def test_page_without_a_key_asks_for_one_and_then_lists_jobs(anonymous_page, dashboard, succeeded_job):
    page = anonymous_page
    page.goto(dashboard.url)
    dialog = page.locator("#key-dialog")
    expect(dialog).to_be_visible()
    expect(page.locator("#key-reason")).to_contain_text("API key")
    page.fill("#key-input", API_KEY)
    page.click("#key-save")
    expect(dialog).to_be_hidden()
    expect(page.locator(f"tr.job-row[data-job-id='{succeeded_job['id']}']")).to_be_visible()
    assert page.evaluate("sessionStorage.getItem('selfsample.apiKey')") == API_KEY


def test_job_submitted_through_the_form_is_followed_live_to_succeeded(page, dashboard, cube_scan):
    open_form(page, dashboard)
    page.set_input_files("#file-input", str(cube_scan))
    expect(page.locator("#file-name")).to_contain_text("cube.ply")
    fill_params(page, {**FORM_PARAMS, "label": "submitted-by-form"})
    page.click("#submit-job")

    page.wait_for_url(re.compile(r"#/jobs/[0-9a-f]+$"))
    job_id = page.url.rsplit("/", 1)[-1]
    expect(page.locator("#job-state-slot .badge")).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    job = dashboard.client.get(f"/v1/jobs/{job_id}").json()
    assert job["label"] == "submitted-by-form"
    assert job["params"]["max_iterations"] == int(TINY_JOB["max_iterations"])
    expect(page.locator("#stop-reason")).not_to_have_text("still running")
    expect(page.locator("#download-ply")).to_be_visible()
    expect(page.locator("#job-title")).to_have_text("cube.ply")


def test_job_page_draws_input_and_result_in_3d(page, dashboard, succeeded_job):
    page.goto(dashboard.url + f"#/jobs/{succeeded_job['id']}")
    expect(page.locator("#viewer-result[data-loaded='1']")).to_be_attached(timeout=60_000)
    expect(page.locator("#viewer-result-caption")).to_have_text(f"{succeeded_job['result']['points']:,} points")
    for which in ("input", "result"):
        shot = page.locator(f"#viewer-{which} canvas").screenshot()
        img = image_of(shot)
        background = np.array([0x0F, 0x17, 0x2A], float)
        drawn = np.abs(img - background).sum(axis=2) > 30
        assert pixel_spread(shot) > 5, f"the {which} view is blank"
        assert drawn.mean() > 0.01, f"the {which} view shows almost no points"


@pytest.fixture(scope="module")
def meshed_job(dashboard, cube_scan) -> dict:
    job = dashboard.submit(cube_scan, label="browser-mesh", mesh="alpha_wrap")
    done = dashboard.wait(job["id"])
    assert done["state"] == "succeeded", done
    return done


def _drawn_share(img: np.ndarray) -> float:
    return float((np.abs(img - np.array([0x0F, 0x17, 0x2A], float)).sum(axis=2) > 30).mean())


def test_job_page_shows_the_jobs_mesh_over_its_result_points(page, dashboard, meshed_job):
    page.goto(dashboard.url + f"#/jobs/{meshed_job['id']}")
    expect(page.locator("#viewer-result[data-mesh='1']")).to_be_attached(timeout=60_000)
    expect(page.locator("#viewer-result-caption")).to_contain_text("mesh (alpha wrap)")
    canvas = page.locator("#viewer-result canvas")
    points = image_of(canvas.screenshot())
    page.select_option("#result-shows", "mesh")
    mesh_shot = canvas.screenshot()
    # A surface covers what its points leave between them, shaded by facet.
    assert _drawn_share(image_of(mesh_shot)) > _drawn_share(points) + 0.05
    assert pixel_spread(mesh_shot) > 5
    page.select_option("#result-shows", "both")
    assert np.abs(image_of(canvas.screenshot()) - image_of(mesh_shot)).mean() > 0.1


def test_a_job_without_a_mesh_offers_no_mesh_view(page, dashboard, succeeded_job):
    page.goto(dashboard.url + f"#/jobs/{succeeded_job['id']}")
    expect(page.locator("#viewer-result[data-loaded='1']")).to_be_attached(timeout=60_000)
    expect(page.locator("#result-shows")).to_be_hidden()


def test_colouring_by_displacement_changes_the_result_view(page, dashboard, succeeded_job):
    page.goto(dashboard.url + f"#/jobs/{succeeded_job['id']}")
    expect(page.locator("#viewer-result[data-loaded='1']")).to_be_attached(timeout=60_000)
    canvas = page.locator("#viewer-result canvas")
    by_label = image_of(canvas.screenshot())
    page.select_option("#color-mode", "displacement")
    expect(page.locator("#viewer-legend .ramp")).to_be_visible()
    by_displacement = image_of(canvas.screenshot())
    assert np.abs(by_label - by_displacement).mean() > 1.0


def test_training_curve_is_drawn_with_the_stop_point_marked(page, dashboard, succeeded_job):
    page.goto(dashboard.url + f"#/jobs/{succeeded_job['id']}")
    reason = succeeded_job["result"]["stop_reason"]
    expect(page.locator("#stop-reason")).to_have_attribute("data-reason", reason)
    iterations = succeeded_job["result"]["iterations"]
    expect(page.locator("#training-chart")).to_have_attribute("data-stop-iteration", str(iterations))
    img = image_of(page.locator("#training-chart").screenshot())
    red = (np.abs(img[..., 0] - 0xDC) < 40) & (img[..., 1] < 90) & (img[..., 2] < 90)
    blue = (img[..., 2] > 180) & (img[..., 0] < 90)
    assert red.sum() > 30, "no stop marker on the training curve"
    assert blue.sum() > 30, "no loss line on the training curve"


@pytest.mark.parametrize("fmt", ["ply", "xyz"])
def test_result_downloads_from_the_job_page(page, dashboard, succeeded_job, fmt, tmp_path):
    page.goto(dashboard.url + f"#/jobs/{succeeded_job['id']}")
    with page.expect_download() as info:
        page.click(f"#download-{fmt}")
    download = info.value
    assert download.suggested_filename.endswith(f".{fmt}")
    path = tmp_path / download.suggested_filename
    download.save_as(path)
    cloud = read_scan(path)
    assert len(cloud) == succeeded_job["result"]["points"] == int(TINY_JOB["points"])


def test_file_dropped_on_the_form_is_the_one_uploaded(page, dashboard, cube_scan):
    open_form(page, dashboard)
    payload = list(cube_scan.read_bytes())
    page.evaluate(
        """([bytes, name]) => {
            const dt = new DataTransfer();
            dt.items.add(new File([new Uint8Array(bytes)], name));
            const zone = document.getElementById("dropzone");
            for (const type of ["dragenter", "dragover", "drop"]) {
                zone.dispatchEvent(new DragEvent(type, { dataTransfer: dt, bubbles: true, cancelable: true }));
            }
        }""",
        [payload, "dropped-cube.ply"],
    )
    expect(page.locator("#file-name")).to_contain_text("dropped-cube.ply")
    fill_params(page, FORM_PARAMS)
    page.click("#submit-job")
    page.wait_for_url(re.compile(r"#/jobs/[0-9a-f]+$"))
    job = dashboard.client.get(f"/v1/jobs/{page.url.rsplit('/', 1)[-1]}").json()
    assert job["input"]["filename"] == "dropped-cube.ply"
    assert job["input"]["sha256"] == hashlib.sha256(cube_scan.read_bytes()).hexdigest()
    dashboard.wait(job["id"])


def test_bad_file_shows_the_servers_reason_by_the_file_picker(page, dashboard, tmp_path):
    bad = tmp_path / "notes.xyz"
    bad.write_text("this is not a point cloud\nat all\n")
    with open(bad, "rb") as f:
        api_answer = dashboard.client.post("/v1/jobs", files={"file": (bad.name, f)})
    assert api_answer.status_code == 422
    before = job_count(dashboard)

    open_form(page, dashboard)
    page.set_input_files("#file-input", str(bad))
    page.click("#submit-job")
    error = page.locator("#file-error")
    expect(error).not_to_be_empty()
    assert error.inner_text() == api_answer.json()["errors"][0]["msg"]
    assert "notes.xyz" in error.inner_text()
    assert page.url.endswith("#/new")
    assert job_count(dashboard) == before


def test_invalid_parameter_shows_the_message_next_to_its_field(page, dashboard, cube_scan):
    before = job_count(dashboard)
    open_form(page, dashboard)
    page.set_input_files("#file-input", str(cube_scan))
    fill_params(page, {"points": "-5"})
    page.click("#submit-job")
    expect(page.locator("#param-points-error")).to_contain_text("greater than or equal to 1")
    expect(page.locator(".field[data-field='points']")).to_have_class(re.compile("invalid"))
    assert job_count(dashboard) == before


def test_job_list_filters_by_state(page, dashboard, succeeded_job):
    row = page.locator(f"tr.job-row[data-job-id='{succeeded_job['id']}']")
    page.goto(dashboard.url)
    expect(row).to_be_visible()
    expect(row.locator(".badge")).to_have_text("succeeded")
    expect(row.locator("td.num").first).to_have_text(f"{succeeded_job['input']['points']:,}")
    page.select_option("#state-filter", "failed")
    expect(row).to_have_count(0)
    assert page.url.endswith("#/?state=failed")
    page.select_option("#state-filter", "succeeded")
    expect(row).to_be_visible()


def test_cancel_then_delete_from_the_job_page(page, dashboard, cube_scan):
    job = dashboard.submit(cube_scan, **LONG_JOB, label="to-cancel")
    page.goto(dashboard.url + f"#/jobs/{job['id']}")
    page.click("#cancel-job")
    expect(page.locator("#job-state-slot .badge")).to_have_attribute("data-state", "canceled", timeout=120_000)
    expect(page.locator("#cancel-job")).to_be_hidden()
    page.once("dialog", lambda d: d.accept())
    page.click("#delete-job")
    page.wait_for_url(re.compile(r"#/$"))
    assert dashboard.client.get(f"/v1/jobs/{job['id']}").status_code == 404


def test_job_list_shows_a_new_job_and_its_progress_without_reload(page, dashboard, cube_scan):
    page.goto(dashboard.url)
    expect(page.locator("#jobs-table")).to_be_visible()
    job = dashboard.submit(cube_scan, label="appears-live")
    row = page.locator(f"tr.job-row[data-job-id='{job['id']}']")
    expect(row).to_be_visible(timeout=10_000)
    expect(row).to_contain_text("appears-live")
    expect(row).to_have_attribute("data-state", "succeeded", timeout=JOB_TIMEOUT_MS)
    expect(row.locator("[role=progressbar]")).to_have_attribute("aria-valuenow", "100")


def test_failed_job_page_says_why_it_failed(page, dashboard, cube_scan):
    # keep the worker busy, so the next job waits in the queue while its input is lost
    blocker = dashboard.submit(cube_scan, **LONG_JOB)
    dashboard.wait(blocker["id"], {"training"})
    doomed = dashboard.submit(cube_scan, label="input-lost")
    (dashboard.api.storage_root / "jobs" / doomed["id"] / "input.ply").unlink()
    dashboard.client.post(f"/v1/jobs/{blocker['id']}/cancel")
    page.goto(dashboard.url + f"#/jobs/{doomed['id']}")
    expect(page.locator("#job-state-slot .badge")).to_have_attribute("data-state", "failed", timeout=JOB_TIMEOUT_MS)
    error = dashboard.client.get(f"/v1/jobs/{doomed['id']}").json()["error"]
    expect(page.locator("#job-error")).to_have_text(f"This job failed: {error}")
    expect(page.locator("#viewer-result-caption")).to_have_text("no result: the job failed")


def test_lost_event_stream_is_reported_and_recovers(page, dashboard, cube_scan):
    job = dashboard.submit(cube_scan, **LONG_JOB)
    try:
        page.route("**/events", lambda route: route.abort("connectionrefused"))
        page.goto(dashboard.url + f"#/jobs/{job['id']}")
        banner = page.locator("#banner")
        expect(banner).to_contain_text("Lost the live connection to the server")
        expect(banner).to_contain_text("Cannot reach the server")
        expect(page.locator("#live-status")).to_contain_text("retrying")
        page.unroute("**/events")
        expect(page.locator("#live-status")).to_have_text("● live", timeout=30_000)
        expect(banner).to_be_hidden()
    finally:
        dashboard.client.post(f"/v1/jobs/{job['id']}/cancel")
        dashboard.wait(job["id"])
