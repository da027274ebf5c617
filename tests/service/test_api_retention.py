"""Retention over real HTTP: an expired job answers 410 with the reason, to its owner only.

Two real jobs are trained to the end, then the sweep runs with ``now`` half a
day (the retention here) after a moment between their finishes, instead of
the test waiting: the first expires, the second stays.
"""

from __future__ import annotations

import pytest
from redis import Redis

from harness.api import wait_for_state
from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import write_cube
from worker.records import JobRecords
from worker.retention import DAY, sweep
from worker.storage import open_storage

OWNER, OTHER, ADMIN = "key-a", "key-b", "key-admin"


@pytest.fixture(scope="module")
def service_settings(redis_server, tmp_path_factory):
    return fast_settings(
        tmp_path_factory.mktemp("retention"),
        redis_server.url,
        redis_prefix="retention",
        queue_name="retention",
        api_keys=f"{OWNER},{OTHER}",
        admin_keys=ADMIN,
        retention_days=0.5,
    )


@pytest.fixture(scope="module")
def expired_job(api, workers, tmp_path_factory) -> dict:
    """A job that succeeded, then was swept as if a day had passed."""
    workers.start()
    scan = write_cube(tmp_path_factory.mktemp("scan") / "cube.ply").read_bytes()
    with api.client(OWNER) as c:
        job = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB).json()
        done = wait_for_state(c, job["id"], {"succeeded"})
        kept = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB).json()
        wait_for_state(c, kept["id"], {"succeeded"})
    settings = api.settings
    records = JobRecords(Redis.from_url(settings.redis_url), settings.redis_prefix)
    storage = open_storage(settings.storage_url)
    first, second = records.get(done["id"]).finished_at, records.get(kept["id"]).finished_at
    assert first < second
    assert sweep(records, storage, settings.retention_days, now=first + 0.4 * DAY).expired == []
    # half a day after a moment between the two: the first is past retention, the second not yet
    report = sweep(records, storage, settings.retention_days, now=(first + second) / 2 + 0.5 * DAY)
    assert report.expired == [done["id"]]
    return {**done, "kept": kept["id"]}


@pytest.mark.parametrize("path", ["", "/events", "/result", "/artifacts/curve", "/preview", "/cancel"])
def test_expired_job_answers_410_with_the_reason_to_its_owner_and_the_operator(api, expired_job, path):
    method = "POST" if path == "/cancel" else "GET"
    for key in (OWNER, ADMIN):
        with api.client(key) as c:
            r = c.request(method, f"/v1/jobs/{expired_job['id']}{path}")
        assert r.status_code == 410, r.text
        detail = r.json()["detail"]
        assert "expired" in detail and "succeeded" in detail and "retention of 0.5 days" in detail


def test_expired_job_is_404_to_another_key_like_any_unknown_id(api, expired_job):
    with api.client(OTHER) as c:
        r = c.get(f"/v1/jobs/{expired_job['id']}")
    assert r.status_code == 404
    assert r.json() == {
        "type": "about:blank",
        "title": "Not Found",
        "status": 404,
        "detail": f"no job {expired_job['id']!r}",
    }


def test_expired_job_is_gone_from_list_and_storage_while_newer_ones_stay(api, expired_job):
    with api.client(OWNER) as c:
        ids = {j["id"] for j in c.get("/v1/jobs").json()["items"]}
        assert expired_job["id"] not in ids and expired_job["kept"] in ids
        assert c.get(f"/v1/jobs/{expired_job['kept']}/result").status_code == 200
        assert c.delete(f"/v1/jobs/{expired_job['id']}").status_code == 410
    assert not (api.storage_root / "jobs" / expired_job["id"]).exists()
    assert (api.storage_root / "jobs" / expired_job["kept"]).exists()
