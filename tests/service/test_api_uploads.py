"""Bad uploads are refused with a 4xx and a reason, and leave no job and no file behind."""

from __future__ import annotations

import os

import numpy as np
import pytest

from harness.jobs import TINY_JOB
from harness.shapes import cube_points, write_cube


def _files(api) -> list[str]:
    """Every file under the storage root and the upload staging folder."""
    found = []
    for root in (api.storage_root, api.staging_dir):
        for dirpath, _, names in os.walk(root):
            found += [os.path.join(dirpath, n) for n in names if not n.startswith(".probe")]
    return sorted(found)


@pytest.fixture
def nothing_left_behind(api):
    """Asserts, after the test, that no job record and no file appeared."""
    with api.client() as c:
        before_total = c.get("/v1/jobs").json()["total"]
    before_files = _files(api)
    yield
    with api.client() as c:
        assert c.get("/v1/jobs").json()["total"] == before_total
    assert _files(api) == before_files


@pytest.fixture
def ply(tmp_path) -> bytes:
    return write_cube(tmp_path / "cube.ply").read_bytes()


def _post(api, files=None, data=None, **kwargs):
    with api.client() as c:
        return c.post("/v1/jobs", files=files, data=data, **kwargs)


def _reason(response) -> str:
    return response.json()["detail"]


@pytest.mark.parametrize(
    "name, content, expected",
    [
        ("empty.ply", b"", "empty"),
        ("garbage.ply", b"this is not a ply file\n" * 50, "ply"),
        ("cube.dwg", b"AC1032\x00\x01" * 200, "unknown scan format"),
        ("cube.obj", b"v 0 0 0\n" * 200, "identical"),
        ("cut.las", b"LASF" + b"\x00" * 50, "LAS"),
        ("few.xyz", b"0 0 0\n1 1 1\n2 2 3\n", "points"),
        ("words.xyz", b"1 2 3\nfour five six\n" * 100, "line"),
        ("nan.xyz", b"1 2 3\n" * 150 + b"nan 2 3\n", "finite"),
    ],
)
def test_unusable_scan_gets_422_with_the_reason_and_leaves_nothing(api, nothing_left_behind, name, content, expected):
    r = _post(api, files={"file": (name, content)}, data=TINY_JOB)
    assert r.status_code == 422, r.text
    assert expected.lower() in _reason(r).lower()
    assert "upload-" not in _reason(r)  # the reason names the client's file, not our staging file


@pytest.mark.parametrize(
    "fields, expected",
    [
        ({"mode": "sharpest"}, "mode"),
        ({"points": "-5"}, "points"),
        ({"points": "many"}, "points"),
        ({"max_iterations": "0"}, "max_iterations"),
        ({"p_target": "0.1", "p_source": "0.9"}, "p_source must not exceed p_target"),
        ({"colour": "red"}, "unknown job parameter 'colour'"),
        ({"points": str(10**9)}, "points"),
    ],
)
def test_invalid_parameters_get_422_naming_the_field(api, nothing_left_behind, ply, fields, expected):
    r = _post(api, files={"file": ("cube.ply", ply)}, data={**TINY_JOB, **fields})
    assert r.status_code == 422, r.text
    assert expected in _reason(r) or any(expected in e["loc"] for e in r.json()["errors"])


def test_missing_file_field_gets_422(api, nothing_left_behind, ply):
    r = _post(api, files={"scan": ("cube.ply", ply)}, data=TINY_JOB)
    assert r.status_code == 422 and "'file'" in _reason(r)
    r = _post(api, data={k: v for k, v in TINY_JOB.items() if k != "mode"}, files={"mode": (None, "sharp")})
    assert r.status_code == 422 and "field 'file'" in _reason(r)


def test_non_multipart_body_gets_415(api, nothing_left_behind, ply):
    r = _post(api, content=ply, headers={"content-type": "application/octet-stream"})
    assert r.status_code == 415 and "multipart/form-data" in _reason(r)


def test_malformed_multipart_gets_400(api, nothing_left_behind):
    r = _post(
        api, content=b"--xyz\r\ngarbage without headers", headers={"content-type": "multipart/form-data; boundary=xyz"}
    )
    assert r.status_code in (400, 422), r.text


def test_oversized_upload_gets_413_with_content_length(api, nothing_left_behind):
    big = b"0 0 0\n" * (api.settings.max_upload_bytes // 6 + 50_000)
    r = _post(api, files={"file": ("big.xyz", big)}, data=TINY_JOB)
    assert r.status_code == 413
    assert str(api.settings.max_upload_bytes) in _reason(r)


def test_oversized_chunked_upload_is_cut_off_with_413(api, nothing_left_behind):
    """No Content-Length: the server counts the streamed bytes and stops at the limit."""
    boundary = "b0undary"
    head = (f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.xyz"\r\n\r\n').encode()
    line = b"0.5 0.25 0.125\n" * 4096

    def body():
        yield head
        for _ in range(api.settings.max_upload_bytes // len(line) + 8):
            yield line
        yield f"\r\n--{boundary}--\r\n".encode()

    r = _post(api, content=body(), headers={"content-type": f"multipart/form-data; boundary={boundary}"})
    assert r.status_code == 413


def test_explicit_format_field_reads_a_file_with_an_odd_name(api, tmp_path):
    path = tmp_path / "scan.dat"
    np.savetxt(path, cube_points(500))
    r = _post(api, files={"file": ("scan.dat", path.read_bytes())}, data={**TINY_JOB, "format": "xyz"})
    assert r.status_code == 202, r.text
    assert r.json()["input"]["format"] == "xyz" and r.json()["input"]["points"] == 500
