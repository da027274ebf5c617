"""Uploads in the read-only scan formats, through the real app: detected from the content, stored as sent."""

from __future__ import annotations

from harness.jobs import TINY_JOB
from harness.scans import las_bytes
from harness.shapes import cube_points


def test_las_upload_is_detected_from_its_content_and_queued(api):
    data = las_bytes(cube_points(500))
    with api.client() as c:
        r = c.post("/v1/jobs", files={"file": ("survey.bin", data)}, data=TINY_JOB)
    assert r.status_code == 202, r.text
    summary = r.json()["input"]
    assert summary["format"] == "las" and summary["points"] == 500 and summary["scans"] == 1


def test_truncated_las_upload_gets_422_with_the_reason(api):
    data = las_bytes(cube_points(500))
    with api.client() as c:
        r = c.post("/v1/jobs", files={"file": ("survey.las", data[: len(data) // 2])}, data=TINY_JOB)
    assert r.status_code == 422, r.text
    reason = r.json()["detail"]
    assert "survey.las" in reason and "truncated" in reason and "upload-" not in reason
