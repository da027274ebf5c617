"""The dashboard under tenancy: an operator key gets an Owner column, a station key its own jobs only."""

from __future__ import annotations

import pytest
from playwright.sync_api import expect

from harness.api import serve_app, stop_app
from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import write_cube
from service.auth import key_id

pytestmark = pytest.mark.slow

STATION, OTHER_STATION, OPERATOR = "station-key", "other-station-key", "operator-key"


@pytest.fixture(scope="module")
def live(redis_server, tmp_path_factory):
    """The API with no worker: submitted jobs stay queued, which is all a list needs."""
    tmp = tmp_path_factory.mktemp("owners")
    settings = fast_settings(
        tmp,
        redis_server.url,
        redis_prefix="owners",
        queue_name="owners",
        api_keys=f"{STATION},{OTHER_STATION}",
        admin_keys=OPERATOR,
    )
    api = serve_app(settings)
    scan = write_cube(tmp / "cube.ply").read_bytes()
    for key, name in ((STATION, "mine.ply"), (OTHER_STATION, "theirs.ply")):
        with api.client(key) as c:
            assert c.post("/v1/jobs", files={"file": (name, scan)}, data=TINY_JOB).status_code == 202
    yield api
    stop_app(api)


def _list_page(browser, live, key: str):
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    context.add_init_script(f"sessionStorage.setItem('selfsample.apiKey', {key!r});")
    page = context.new_page()
    page.goto(live.url + "/")
    expect(page.locator("#jobs-table tbody tr.job-row")).not_to_have_count(0)
    return context, page


def test_operator_sees_every_keys_jobs_with_an_owner_column(browser, live):
    context, page = _list_page(browser, live, OPERATOR)
    try:
        expect(page.locator("#jobs-table tbody tr.job-row")).to_have_count(2)
        expect(page.locator("#jobs-table thead th").last).to_have_text("Owner")
        owners = page.locator("#jobs-table td.owner").all_inner_texts()
        assert sorted(owners) == sorted([key_id(STATION), key_id(OTHER_STATION)])
        assert STATION not in page.content(), "owners are key ids, never keys"
    finally:
        context.close()


def test_station_sees_only_its_own_jobs_and_no_owner_column(browser, live):
    context, page = _list_page(browser, live, STATION)
    try:
        expect(page.locator("#jobs-table tbody tr.job-row")).to_have_count(1)
        expect(page.locator("#jobs-table tbody")).to_contain_text("mine.ply")
        expect(page.locator("#jobs-table thead th", has_text="Owner")).to_have_count(0)
    finally:
        context.close()
