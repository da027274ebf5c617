"""Tenancy over real HTTP: a job belongs to the key that created it.

Two station keys and one operator key. Every job route is tried with the
owner's key, another station's and the operator's: another station gets
exactly the 404 a job that never existed gets; the operator sees and
manages everything.
"""

from __future__ import annotations

import re

import pytest
import redis

from harness.api import serve_app, stop_app, wait_for_state
from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import write_cube
from harness.waiting import wait_until
from service.auth import key_id

OWNER, OTHER, ADMIN = "key-a", "key-b", "key-admin"
LONG_JOB = {**TINY_JOB, "max_iterations": "5000", "time_budget": "300"}
UNKNOWN = "0123456789abcdef0123456789abcdef"


@pytest.fixture(scope="module")
def service_settings(redis_server, tmp_path_factory):
    return fast_settings(
        tmp_path_factory.mktemp("tenancy"),
        redis_server.url,
        redis_prefix="tenancy",
        queue_name="tenancy",
        api_keys=f"{OWNER},{OTHER}",
        admin_keys=ADMIN,
    )


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> bytes:
    return write_cube(tmp_path_factory.mktemp("scan") / "cube.ply").read_bytes()


def _submit(api, key: str, scan: bytes, data: dict = TINY_JOB, **kwargs) -> dict:
    with api.client(key) as c:
        r = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=data, **kwargs)
    assert r.status_code == 202, r.text
    return r.json()


@pytest.fixture(scope="module")
def owned_job(api, workers, scan) -> dict:
    """OWNER's job, trained to the end: every read route has something to return."""
    workers.start()
    job = _submit(api, OWNER, scan, headers={"Idempotency-Key": "scan-1"})
    with api.client(OWNER) as c:
        return wait_for_state(c, job["id"], {"succeeded"})


# method, path under /v1/jobs/{id}, status for the owner and the operator
ROUTES = [
    ("GET", "", 200),
    ("GET", "/events", 200),
    ("GET", "/result", 200),
    ("GET", "/result?format=xyz", 200),
    ("GET", "/artifacts/labels", 200),
    ("GET", "/artifacts/curve", 200),
    ("GET", "/artifacts/preview_input", 200),
    ("GET", "/artifacts/preview_result", 200),
    ("GET", "/artifacts/nonsense", 422),
    ("GET", "/preview?which=input&max_points=500", 200),
    ("GET", "/preview?which=result&max_points=500", 200),
    ("POST", "/cancel", 409),  # it already succeeded
]


@pytest.mark.parametrize("caller", [OWNER, ADMIN, OTHER])
@pytest.mark.parametrize("method,path,expected", ROUTES, ids=[f"{m} {p or '/'}" for m, p, _ in ROUTES])
def test_every_job_route_serves_owner_and_operator_and_is_404_to_another_key(
    api, owned_job, caller, method, path, expected
):
    job_id = owned_job["id"]
    with api.client(caller) as c:
        r = c.request(method, f"/v1/jobs/{job_id}{path}")
        if caller != OTHER:
            assert r.status_code == expected, r.text
            return
        missing = c.request(method, f"/v1/jobs/{UNKNOWN}{path}")
    assert r.status_code == missing.status_code == 404
    assert r.text == missing.text.replace(UNKNOWN, job_id), "another key's job reads as one that does not exist"
    assert r.headers["content-type"] == missing.headers["content-type"]


def not_found(job_id: str) -> dict:
    """The one 404 a job route answers, the same problem for an unknown id and another key's."""
    return {"type": "about:blank", "title": "Not Found", "status": 404, "detail": f"no job {job_id!r}"}


def test_every_job_route_in_the_schema_is_404_to_another_key(api, owned_job):
    """Read from the OpenAPI paths, so a route added later is covered without touching this test."""
    job_id = owned_job["id"]
    with api.client(OTHER) as c:
        paths = c.get("/openapi.json").json()["paths"]
        tried = []
        for template, operations in paths.items():
            if not template.startswith("/v1/jobs/{"):
                continue
            assert template.startswith("/v1/jobs/{job_id}"), f"{template}: name the job's id job_id"
            path = re.sub(r"\{[^}]+\}", "x", template.replace("{job_id}", job_id))
            for method in operations:
                r = c.request(method.upper(), path)
                assert r.status_code == 404 and r.json() == not_found(job_id), (method, template, r.text)
                tried.append(f"{method} {template}")
    assert len(tried) >= 7, tried
    with api.client(OWNER) as c:
        assert c.get(f"/v1/jobs/{job_id}").json()["state"] == "succeeded", "DELETE by another key changed nothing"


def test_a_status_poll_reads_the_jobs_record_from_redis_once(api, owned_job, service_settings):
    """The access check reads the whole record and the route shows that one: a poll
    costs one Redis read of the job, whoever asks, and another key's poll no more."""
    key = f"{service_settings.redis_prefix}:job:{owned_job['id']}"
    conn = redis.Redis.from_url(service_settings.redis_url)
    for caller, status in ((OWNER, 200), (ADMIN, 200), (OTHER, 404)):
        with conn.monitor() as monitor, api.client(caller) as c:
            assert c.get(f"/v1/jobs/{owned_job['id']}").status_code == status
            token = f"end-of-poll-{caller}"
            conn.echo(token)
            seen = []
            while token not in (command := monitor.next_command())["command"]:
                if key in command["command"].split():
                    seen.append(command["command"].split()[0])
        assert seen == ["HGETALL"], (caller, seen)


def test_another_keys_cancel_and_delete_are_404_and_change_nothing(api, owned_job, scan):
    running = _submit(api, OWNER, scan, LONG_JOB)
    with api.client(OTHER) as c:
        assert c.post(f"/v1/jobs/{running['id']}/cancel").status_code == 404
        assert c.delete(f"/v1/jobs/{owned_job['id']}").status_code == 404
    with api.client(OWNER) as c:
        assert c.get(f"/v1/jobs/{running['id']}").json()["cancel_requested"] is False
        assert c.get(f"/v1/jobs/{owned_job['id']}/result").status_code == 200
        assert c.post(f"/v1/jobs/{running['id']}/cancel").status_code == 202
        wait_for_state(c, running["id"], {"canceled"}, timeout=60)
        assert c.delete(f"/v1/jobs/{running['id']}").status_code == 204


def test_operator_key_cancels_and_deletes_any_keys_job(api, owned_job, scan):
    theirs = _submit(api, OTHER, scan, LONG_JOB)
    with api.client(ADMIN) as c:
        assert c.post(f"/v1/jobs/{theirs['id']}/cancel").status_code == 202
        wait_for_state(c, theirs["id"], {"canceled"}, timeout=60)
        assert c.delete(f"/v1/jobs/{theirs['id']}").status_code == 204
    with api.client(OTHER) as c:
        assert c.get(f"/v1/jobs/{theirs['id']}").status_code == 404


def test_each_key_lists_only_its_own_jobs_and_the_operator_lists_all(api, owned_job, scan):
    theirs = _submit(api, OTHER, scan)
    with api.client(OWNER) as a, api.client(OTHER) as b, api.client(ADMIN) as op:
        mine, other, every = a.get("/v1/jobs").json(), b.get("/v1/jobs").json(), op.get("/v1/jobs").json()
        assert mine["scope"] == other["scope"] == "own" and every["scope"] == "all"
        assert {j["owner"] for j in mine["items"]} == {key_id(OWNER)}
        assert {j["owner"] for j in other["items"]} == {key_id(OTHER)}
        assert theirs["id"] not in {j["id"] for j in mine["items"]}
        assert owned_job["id"] not in {j["id"] for j in other["items"]}
        assert every["total"] == mine["total"] + other["total"]
        assert {j["id"] for j in every["items"]} == {j["id"] for j in mine["items"] + other["items"]}
        page = a.get("/v1/jobs", params={"limit": 1}).json()
        assert page["total"] == mine["total"] and len(page["items"]) == 1
        assert page["next_offset"] == (1 if mine["total"] > 1 else None)
        succeeded = a.get("/v1/jobs", params={"state": "succeeded"}).json()
        assert succeeded["total"] == sum(j["state"] == "succeeded" for j in mine["items"])
        assert OWNER not in a.get(f"/v1/jobs/{owned_job['id']}").text, "the key itself is never shown"


def test_idempotency_keys_are_per_api_key(api, owned_job, scan):
    again = _submit(api, OWNER, scan, headers={"Idempotency-Key": "scan-1"})
    assert again["id"] == owned_job["id"]
    theirs = _submit(api, OTHER, scan, headers={"Idempotency-Key": "scan-1"})
    assert theirs["id"] != owned_job["id"] and theirs["owner"] == key_id(OTHER)


def test_without_keys_every_job_is_anonymous_and_visible(service_settings, owned_job, scan):
    """The same Redis and storage served without keys (`selfsample serve` on one machine)."""
    open_settings = service_settings.model_copy(update={"api_keys": [], "admin_keys": [], "allow_anonymous": True})
    live = serve_app(open_settings)
    try:
        with live.client(None) as c:
            job = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB).json()
            assert job["owner"] == "anonymous"
            listed = c.get("/v1/jobs", params={"limit": 500}).json()
            assert listed["scope"] == "all"
            assert {job["id"], owned_job["id"]} <= {j["id"] for j in listed["items"]}
            assert c.get(f"/v1/jobs/{owned_job['id']}/result").status_code == 200
            # nothing more to learn from training it: stop it, so the module's worker is free
            assert c.post(f"/v1/jobs/{job['id']}/cancel").status_code in (200, 202)
            wait_until(
                lambda: c.get(f"/v1/jobs/{job['id']}").json()["state"] in ("canceled", "succeeded"),
                120,
                what="the anonymous job to end",
            )
    finally:
        stop_app(live)
