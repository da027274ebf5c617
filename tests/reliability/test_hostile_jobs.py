"""Scans that pass the upload checks but are odd (extreme coordinates, degenerate shapes)
end as succeeded or as failed with a reason, and the worker that ran them lives on."""

from __future__ import annotations

import numpy as np
import pytest

from harness.api import wait_for_state
from harness.jobs import TINY_JOB
from harness.shapes import cube_points
from harness.waiting import wait_until
from selfsample.io import write_scan

pytestmark = pytest.mark.slow

ODD_CLOUDS = {
    "huge-coordinates": cube_points(300) * 1e29,
    "far-from-origin": cube_points(300) * 1e-3 + 1e9,
    "collinear": np.column_stack([np.linspace(0, 1, 300), np.zeros(300), np.zeros(300)]),
    "two-clusters-of-duplicates": np.vstack([np.zeros((150, 3)), np.ones((150, 3))]),
}


def test_odd_but_valid_scans_never_crash_a_worker(api, workers, tmp_path):
    worker = workers.start()
    with api.client() as c:
        ids = {}
        for name, points in ODD_CLOUDS.items():
            scan = write_scan(tmp_path / f"{name}.ply", points).read_bytes()
            r = c.post("/v1/jobs", files={"file": (f"{name}.ply", scan)}, data={**TINY_JOB, "points": "600"})
            assert r.status_code == 202, (name, r.text)
            ids[name] = r.json()["id"]
        outcomes = {
            name: wait_for_state(c, job_id, {"succeeded", "failed", "canceled"}, timeout=180)
            for name, job_id in ids.items()
        }
    for name, job in outcomes.items():
        assert job["state"] in ("succeeded", "failed"), (name, job["state"])
        if job["state"] == "failed":
            assert job["error"] and "internal error" not in job["error"], (name, job["error"])
        else:
            assert job["result"]["points"] == 600
    wait_until(lambda: not worker.horse_pids(), 30, what="the last job process to exit")
    assert worker.proc.poll() is None, "the worker is alive"
    assert "Traceback" not in worker.log()
