"""Cancel, delete, idempotency, API keys, probes and metrics, over real HTTP.

Tests run in file order: the first one needs the queue without a worker.
"""

from __future__ import annotations

import pytest

from harness.api import wait_for_state
from harness.jobs import TINY_JOB
from harness.shapes import write_cube
from harness.waiting import wait_until

LONG_JOB = {**TINY_JOB, "max_iterations": "5000", "time_budget": "300"}


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> bytes:
    return write_cube(tmp_path_factory.mktemp("scan") / "cube.ply").read_bytes()


def _submit(c, scan: bytes, data: dict = TINY_JOB, **kwargs) -> dict:
    r = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=data, **kwargs)
    assert r.status_code == 202, r.text
    return r.json()


def test_canceled_queued_job_never_runs(api, workers, scan):
    with api.client() as c:
        queued = _submit(c, scan)
        r = c.post(f"/v1/jobs/{queued['id']}/cancel")
        assert r.status_code == 202 and r.json()["state"] == "canceled"
        workers.start()
        later = _submit(c, scan)
        wait_for_state(c, later["id"], {"succeeded"})  # the worker has drained the queue
        job = c.get(f"/v1/jobs/{queued['id']}").json()
    assert job["state"] == "canceled"
    assert job["attempts"] == 0 and job["started_at"] is None and job["result"] is None
    with api.client() as c:
        assert c.post(f"/v1/jobs/{queued['id']}/cancel").status_code == 409


def test_canceled_running_job_stops_promptly(api, workers, scan):
    with api.client() as c:
        job = _submit(c, scan, LONG_JOB)
        wait_until(
            lambda: (c.get(f"/v1/jobs/{job['id']}").json().get("progress") or {}).get("iteration", 0) >= 4,
            120,
            what="training to start",
        )
        asked = c.post(f"/v1/jobs/{job['id']}/cancel")
        assert asked.status_code == 202 and asked.json()["cancel_requested"] is True
        done = wait_for_state(c, job["id"], {"canceled", "succeeded", "failed"}, timeout=30)
        assert c.get(f"/v1/jobs/{job['id']}/result").status_code == 409
    assert done["state"] == "canceled"
    assert done["progress"]["iteration"] < 5000
    assert any(e["message"] == "canceled while running" for e in done["log"])


def test_idempotency_key_returns_the_same_job_instead_of_a_second(api, scan):
    headers = {"Idempotency-Key": "station-7-scan-42"}
    with api.client() as c:
        total = c.get("/v1/jobs").json()["total"]
        first = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB, headers=headers)
        again = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB, headers=headers)
        assert first.status_code == again.status_code == 202
        assert again.json()["id"] == first.json()["id"]
        assert again.headers["idempotent-replayed"] == "true"
        other = c.post(
            "/v1/jobs", files={"file": ("cube.ply", scan)}, data={**TINY_JOB, "points": "4000"}, headers=headers
        )
        assert other.status_code == 422 and "Idempotency-Key" in other.json()["detail"]
        assert c.get("/v1/jobs").json()["total"] == total + 1
        wait_for_state(c, first.json()["id"], {"succeeded"})


def test_requests_without_a_valid_key_get_401(api, scan):
    with api.client(key=None) as c:
        assert c.get("/v1/jobs").status_code == 401
        r = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB)
        assert r.status_code == 401 and "X-API-Key" in r.json()["detail"]
        assert c.get("/healthz").status_code == 200
    with api.client(key="test-kez") as c:
        assert c.get("/v1/jobs").status_code == 401
    with api.client() as c:
        assert c.get("/v1/jobs").status_code == 200


def test_delete_removes_record_and_files_but_refuses_a_running_job(api, scan):
    with api.client() as c:
        job = _submit(c, scan)
        done = wait_for_state(c, job["id"], {"succeeded"})
        folder = api.storage_root / "jobs" / job["id"]
        assert (folder / "result.ply").exists()
        assert c.delete(f"/v1/jobs/{done['id']}").status_code == 204
        assert c.get(f"/v1/jobs/{done['id']}").status_code == 404
        assert not folder.exists()
        running = _submit(c, scan, LONG_JOB)
        wait_for_state(c, running["id"], {"training"})
        r = c.delete(f"/v1/jobs/{running['id']}")
        assert r.status_code == 409 and "cancel it first" in r.json()["detail"]
        c.post(f"/v1/jobs/{running['id']}/cancel")
        wait_for_state(c, running["id"], {"canceled"}, timeout=30)
        assert c.delete(f"/v1/jobs/{running['id']}").status_code == 204


def test_unknown_job_is_404(api):
    with api.client() as c:
        assert c.get("/v1/jobs/0123456789abcdef0123456789abcdef").status_code == 404
        assert c.post("/v1/jobs/nope/cancel").status_code == 404


def test_readyz_counts_workers_and_metrics_expose_queue_state(api):
    with api.client(key=None) as c:
        ready = c.get("/readyz")
        metrics = c.get("/metrics").text
    assert ready.status_code == 200
    assert ready.json()["redis"] and ready.json()["storage"] and ready.json()["workers"] >= 1
    assert 'selfsample_jobs{state="succeeded"}' in metrics
    assert "selfsample_workers" in metrics
    assert 'selfsample_http_requests_total{method="POST",route="/v1/jobs",status="202"}' in metrics


def test_openapi_documents_the_multipart_upload(api):
    with api.client(key=None) as c:
        schema = c.get("/openapi.json").json()
    body = schema["paths"]["/v1/jobs"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert body["properties"]["file"]["format"] == "binary"
    assert {"mode", "points", "time_budget", "max_iterations", "seed"} <= set(body["properties"])
