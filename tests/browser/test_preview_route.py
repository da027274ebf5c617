"""``GET /v1/jobs/{id}/preview``, the 3D view's data, over real HTTP against the live stack."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from harness.jobs import LONG_JOB
from harness.shapes import cube_points
from selfsample.io import read_scan
from service.routes.preview import MAX_PREVIEW_POINTS, subsample

pytestmark = pytest.mark.slow


def decode(resp) -> dict:
    """The packed body: float32 xyz, float32 displacement, uint8 label (see preview.py)."""
    n = int(resp.headers["X-Point-Count"])
    body = resp.content
    assert len(body) == 17 * n
    origin = np.array([float(v) for v in resp.headers["X-Origin"].split(",")])
    xyz = np.frombuffer(body, "<f4", 3 * n).reshape(n, 3).astype(np.float64) + origin
    return {
        "n": n,
        "total": int(resp.headers["X-Total-Points"]),
        "points": xyz,
        "displacement": np.frombuffer(body, "<f4", n, offset=12 * n),
        "labels": np.frombuffer(body, np.uint8, n, offset=16 * n),
        "has_labels": resp.headers["X-Has-Labels"] == "1",
        "has_displacement": resp.headers["X-Has-Displacement"] == "1",
    }


def test_result_preview_carries_labels_and_distance_to_the_input(dashboard, succeeded_job, tmp_path):
    job_id = succeeded_job["id"]
    resp = dashboard.client.get(f"/v1/jobs/{job_id}/preview", params={"which": "result"})
    assert resp.status_code == 200
    assert resp.headers["content-type"] == "application/octet-stream"
    got = decode(resp)
    result_file = tmp_path / "result.ply"
    result_file.write_bytes(dashboard.client.get(f"/v1/jobs/{job_id}/result").content)
    result = read_scan(result_file).points
    assert got["n"] == got["total"] == len(result)
    assert np.allclose(got["points"], result, atol=1e-5)
    assert got["has_labels"] and got["has_displacement"]
    labelled = tmp_path / "labels.ply"
    labelled.write_bytes(dashboard.client.get(f"/v1/jobs/{job_id}/artifacts/labels").content)
    inputs = read_scan(labelled).points
    expected = cKDTree(inputs).query(result)[0]
    assert np.allclose(got["displacement"], expected, atol=1e-5)
    assert set(np.unique(got["labels"])) <= {0, 1}


def test_input_preview_after_success_shows_the_engines_labels(dashboard, succeeded_job):
    resp = dashboard.client.get(f"/v1/jobs/{succeeded_job['id']}/preview", params={"which": "input"})
    got = decode(resp)
    assert got["n"] == succeeded_job["input"]["points"]
    assert got["has_labels"] and not got["has_displacement"]
    assert got["labels"].sum() == succeeded_job["result"]["positives"]


def test_input_preview_exists_before_the_job_has_run(dashboard, cube_scan):
    job = dashboard.submit(cube_scan, **LONG_JOB)
    try:
        resp = dashboard.client.get(f"/v1/jobs/{job['id']}/preview", params={"which": "input", "max_points": 500})
        assert resp.status_code == 200
        got = decode(resp)
        assert got["n"] == 500 and got["total"] == 2000
        assert not got["has_labels"]
        cube = cube_points(2000)
        distance = cKDTree(cube).query(got["points"])[0]
        assert distance.max() < 1e-6  # each preview point is one of the input's
        early = dashboard.client.get(f"/v1/jobs/{job['id']}/preview", params={"which": "result"})
        assert early.status_code == 409
        assert "no result" in early.json()["detail"]
    finally:
        dashboard.client.post(f"/v1/jobs/{job['id']}/cancel")
        dashboard.wait(job["id"])


def test_preview_asks_are_checked(dashboard, succeeded_job):
    base = f"/v1/jobs/{succeeded_job['id']}/preview"
    assert dashboard.client.get(base, params={"max_points": 0}).status_code == 422
    huge = dashboard.client.get(base, params={"max_points": 10**9})  # capped, not refused
    assert huge.status_code == 200 and int(huge.headers["X-Point-Count"]) <= MAX_PREVIEW_POINTS
    assert dashboard.client.get(base, params={"which": "both"}).status_code == 422
    missing = dashboard.client.get("/v1/jobs/nope/preview")
    assert missing.status_code == 404 and "no job" in missing.json()["detail"]
    with dashboard.api.client(key=None) as anonymous:
        assert anonymous.get(base).status_code == 401


def test_subsample_keeps_at_most_the_limit_in_file_order():
    keep = subsample(5 * MAX_PREVIEW_POINTS, MAX_PREVIEW_POINTS)
    assert len(keep) == MAX_PREVIEW_POINTS == len(np.unique(keep))
    assert np.all(np.diff(keep) > 0)
    assert np.array_equal(subsample(10, MAX_PREVIEW_POINTS), np.arange(10))
