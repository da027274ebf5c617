"""Redis restarts (AOF, as in docker-compose.yml) while jobs are queued and running: none is lost.

The API answers 503 while Redis is down (never a 500), the busy worker rides
through the outage (RQ's own worker would die on the missed heartbeat; see
:meth:`worker.rqworker.Worker.maintain_heartbeats`), and once Redis is back
every job, queued or running before, runs to success and is still listed.
"""

from __future__ import annotations

import time

import pytest

from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import write_cube
from harness.waiting import wait_until

pytestmark = pytest.mark.slow

JOB = {**TINY_JOB, "max_iterations": "40", "min_iterations": "40", "eval_interval": "5"}


@pytest.fixture(scope="module")
def service_settings(persistent_redis, tmp_path_factory):
    return fast_settings(tmp_path_factory.mktemp("redis-restart"), persistent_redis.url)


def _submit(client, scan: bytes) -> str:
    r = client.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=JOB)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _state(client, job_id: str) -> str:
    return client.get(f"/v1/jobs/{job_id}").json()["state"]


def test_jobs_queued_and_running_survive_two_redis_restarts(api, workers, persistent_redis, tmp_path):
    scan = write_cube(tmp_path / "cube.ply").read_bytes()
    worker = workers.start()
    with api.client() as c:
        ids = [_submit(c, scan) for _ in range(3)]
        wait_until(lambda: _state(c, ids[0]) == "training", 60, what="the first job to train")
        assert _state(c, ids[2]) == "queued"

        for restart in range(2):
            persistent_redis.stop()
            outage = c.get(f"/v1/jobs/{ids[0]}")
            assert outage.status_code == 503, outage.text
            assert "redis" in outage.json()["detail"].lower()
            health = c.get("/healthz")
            assert health.status_code == 200
            time.sleep(1.0)
            persistent_redis.start()
            if restart == 0:  # the second restart hits whichever job runs by then
                wait_until(
                    lambda: (
                        any(_state(c, i) in ("training", "synthesising") for i in ids[1:])
                        or all(_state(c, i) == "succeeded" for i in ids)
                    ),
                    90,
                    what="another job to run after the first restart",
                )

        def all_done():
            states = [_state(c, i) for i in ids]
            return states if all(s in ("succeeded", "failed", "canceled") for s in states) else None

        states = wait_until(all_done, 240, interval=0.5, what="every job to finish")
        listed = {j["id"] for j in c.get("/v1/jobs", params={"limit": 500}).json()["items"]}
        results = [c.get(f"/v1/jobs/{i}/result") for i in ids]

    assert states == ["succeeded"] * 3, [c_.text for c_ in results]
    assert set(ids) <= listed
    assert all(r.status_code == 200 and r.content.startswith(b"ply") for r in results)
    assert worker.proc.poll() is None, "a Redis restart must not end the worker: " + worker.log()[-3000:]
    assert "heartbeat for job" in worker.log()  # it was busy during an outage, and rode it out
