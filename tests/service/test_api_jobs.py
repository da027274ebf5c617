"""Jobs end to end: real HTTP to the app, a real redis-server, a real ``rq worker``."""

from __future__ import annotations

import hashlib
import io
import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import plyfile
import pytest
import trimesh
from scipy.spatial import cKDTree

from harness.api import wait_for_state
from harness.jobs import TINY_JOB
from harness.shapes import cube_points, write_cube
from selfsample.io import read_scan, write_scan
from service import result_formats as service_result_formats

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def worker(workers):
    return workers.start()


@pytest.fixture(scope="module")
def finished_ply_job(api, worker, tmp_path_factory):
    """One tiny PLY job, of a cube whose x > 0 half is red and the rest blue, asking for a
    mesh, run to the end; several tests read what it produced."""
    points = cube_points(2000)
    red = (points[:, 0] > 0).astype(np.uint8) * 255
    colours = {"red": red, "green": np.zeros(2000, np.uint8), "blue": 255 - red}
    scan = write_scan(tmp_path_factory.mktemp("scan") / "cube.ply", points, extra=colours)
    with api.client() as c:
        data = {**TINY_JOB, "mesh": "advancing_front"}
        r = c.post("/v1/jobs", files={"file": ("cube.ply", scan.read_bytes())}, data=data)
        assert r.status_code == 202, r.text
        job = r.json()
        return wait_for_state(c, job["id"], {"succeeded", "failed", "canceled"}), r


def test_post_answers_202_with_location_and_queued_job(finished_ply_job):
    _, response = finished_ply_job
    body = response.json()
    assert response.headers["location"] == f"/v1/jobs/{body['id']}"
    assert body["state"] == "queued"
    assert body["input"]["points"] == 2000 and body["input"]["format"] == "ply"
    assert body["input"]["attributes"] == ["blue", "green", "red"]
    assert body["params"]["max_iterations"] == 12
    assert response.headers["retry-after"] == "5"


def test_ply_job_succeeds_and_downloads_a_ply_with_the_requested_point_count(api, finished_ply_job):
    job, _ = finished_ply_job
    assert job["state"] == "succeeded", job
    assert job["result"]["points"] == 3000
    assert job["result"]["stop_reason"] == "max_iterations"
    assert job["progress"]["iteration"] == 12
    with api.client() as c:
        r = c.get(f"/v1/jobs/{job['id']}/result", params={"format": "ply"})
    assert r.status_code == 200
    assert "cube-consolidated.ply" in r.headers["content-disposition"]
    vertex = plyfile.PlyData.read(io.BytesIO(r.content))["vertex"]
    assert len(vertex) == 3000
    assert {"x", "y", "z", "nx", "ny", "nz"} <= set(vertex.data.dtype.names)
    pts = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    assert np.all(np.isfinite(pts)) and np.abs(pts).max() < 3  # in the input's frame (a 2-unit cube)
    red_half = pts[:, 0] > 0.2  # clear of the colour boundary at x = 0
    assert (vertex["red"][red_half] == 255).mean() > 0.95 and (vertex["blue"][pts[:, 0] < -0.2] == 255).mean() > 0.95


def test_same_job_downloads_as_xyz_text(api, finished_ply_job):
    job, _ = finished_ply_job
    with api.client() as c:
        r = c.get(f"/v1/jobs/{job['id']}/result", params={"format": "xyz"})
    assert r.status_code == 200
    table = np.loadtxt(io.StringIO(r.text))
    assert table.shape == (3000, 6)


def test_labelled_input_and_training_curve_are_artefacts(api, finished_ply_job):
    job, _ = finished_ply_job
    with api.client() as c:
        labels = c.get(f"/v1/jobs/{job['id']}/artifacts/labels")
        curve = c.get(f"/v1/jobs/{job['id']}/artifacts/curve")
        preview = c.get(f"/v1/jobs/{job['id']}/artifacts/preview_result")
    vertex = plyfile.PlyData.read(io.BytesIO(labels.content))["vertex"]
    assert len(vertex) == 2000 and set(np.unique(vertex["label"])) <= {0, 1}
    assert int(vertex["label"].sum()) == job["result"]["positives"] > 0
    history = curve.json()["history"]
    assert [h["iteration"] for h in history] == sorted(h["iteration"] for h in history)
    assert all("loss" in h and "novelty" in h for h in history)
    assert len(plyfile.PlyData.read(io.BytesIO(preview.content))["vertex"]) == 3000


def test_the_mesh_a_job_asked_for_downloads_in_each_format_over_the_results_points(api, finished_ply_job):
    job, _ = finished_ply_job
    with api.client() as c:
        result = c.get(f"/v1/jobs/{job['id']}/result").content
        meshes = {fmt: c.get(f"/v1/jobs/{job['id']}/mesh", params={"format": fmt}) for fmt in ("ply", "obj", "stl")}
        again = c.get(f"/v1/jobs/{job['id']}/mesh", headers={"If-None-Match": meshes["ply"].headers["etag"]})
    vertex = plyfile.PlyData.read(io.BytesIO(result))["vertex"]
    points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    faces = set()
    for fmt, r in meshes.items():
        assert r.status_code == 200, r.text
        assert f"cube-mesh.{fmt}" in r.headers["content-disposition"]
        mesh = trimesh.load(io.BytesIO(r.content), file_type=fmt, force="mesh")
        faces.add(len(mesh.faces))
        assert cKDTree(points).query(mesh.vertices)[0].max() < 1e-4
    assert len(faces) == 1 and faces.pop() > 1000
    assert again.status_code == 304
    assert set(job["result"]["files"]) >= {"mesh.ply", "mesh.obj", "mesh.stl"}


def test_a_job_that_asked_for_no_mesh_answers_404_with_how_to_ask(api, worker, tmp_path):
    scan = write_cube(tmp_path / "plain.ply")
    with api.client() as c:
        job = c.post("/v1/jobs", files={"file": ("plain.ply", scan.read_bytes())}, data=TINY_JOB).json()
        assert wait_for_state(c, job["id"], {"succeeded"})["state"] == "succeeded"
        r = c.get(f"/v1/jobs/{job['id']}/mesh")
        bad = c.post("/v1/jobs", files={"file": ("plain.ply", scan.read_bytes())}, data={**TINY_JOB, "mesh": "poisson"})
    assert r.status_code == 404 and "mesh=advancing_front" in r.json()["detail"]
    assert bad.status_code == 422 and "mesh" in bad.text


def test_job_list_is_newest_first_and_filters_by_state(api, finished_ply_job, tmp_path):
    job, _ = finished_ply_job
    scan = write_cube(tmp_path / "second.ply")
    with api.client() as c:
        newer = c.post(
            "/v1/jobs", files={"file": ("second.ply", scan.read_bytes())}, data={**TINY_JOB, "label": "second"}
        ).json()
        listing = c.get("/v1/jobs", params={"limit": 1}).json()
        assert listing["items"][0]["id"] == newer["id"]
        assert listing["total"] >= 2 and listing["next_offset"] == 1
        page2 = c.get("/v1/jobs", params={"limit": 1, "offset": 1}).json()
        assert page2["items"][0]["id"] != newer["id"]
        done = c.get("/v1/jobs", params={"state": "succeeded"}).json()
        assert job["id"] in [j["id"] for j in done["items"]]
        assert all(j["state"] == "succeeded" for j in done["items"])
        wait_for_state(c, newer["id"], {"succeeded"})


def test_xyz_upload_streams_events_in_order_until_end(api, worker, tmp_path):
    scan = tmp_path / "cube.xyz"
    np.savetxt(scan, cube_points(2000, seed=1))
    with api.client() as c:
        job = c.post("/v1/jobs", files={"file": ("cube.xyz", scan.read_bytes())}, data=TINY_JOB).json()
        with c.stream("GET", f"/v1/jobs/{job['id']}/events", timeout=120) as r:
            assert r.headers["content-type"].startswith("text/event-stream")
            events = list(_sse(r.iter_lines()))
        result = c.get(f"/v1/jobs/{job['id']}/result", params={"format": "xyz"})
        # a client that lost the connection resumes after the last event it saw
        resume_from = events[2]["id"]
        with c.stream("GET", f"/v1/jobs/{job['id']}/events", headers={"Last-Event-ID": resume_from}) as r:
            resumed = list(_sse(r.iter_lines()))
    names = [e["event"] for e in events]
    assert names[-1] == "end" and names.count("end") == 1
    ids = [_event_id(e) for e in events]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    states = [json.loads(e["data"])["state"] for e in events if e["event"] in ("state", "end")]
    assert states == ["queued", "preparing", "training", "synthesising", "succeeded"]
    iterations = [json.loads(e["data"])["progress"]["iteration"] for e in events if e["event"] == "progress"]
    training = [
        json.loads(e["data"])["progress"]["iteration"]
        for e in events
        if e["event"] == "progress" and json.loads(e["data"])["state"] == "training"
    ]
    assert iterations == sorted(iterations) and training
    synthesis = next(
        json.loads(e["data"])
        for e in events
        if e["event"] == "state" and json.loads(e["data"])["state"] == "synthesising"
    )
    assert synthesis["progress"]["iteration"] == 12  # training ran to its budget before synthesis
    assert [e["id"] for e in resumed] == [e["id"] for e in events[3:]]
    assert np.loadtxt(io.StringIO(result.text)).shape == (3000, 6)


def _event_id(event: dict) -> tuple[int, int]:
    ms, seq = event["id"].split("-")
    return int(ms), int(seq)


def test_result_is_409_while_the_job_is_not_finished(api, worker, tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    with api.client() as c:
        job = c.post("/v1/jobs", files={"file": ("cube.ply", scan.read_bytes())}, data=TINY_JOB).json()
        r = c.get(f"/v1/jobs/{job['id']}/result")
        assert r.status_code == 409 and "succeeded" in r.json()["detail"]
        running = c.get(f"/v1/jobs/{job['id']}")
        assert running.headers.get("retry-after") in {"2", "5"}
        wait_for_state(c, job["id"], {"succeeded"})


def _sse(lines):
    """Minimal SSE parser: yields dicts with event, id, data."""
    event: dict[str, str] = {}
    for line in lines:
        if line == "":
            if "data" in event:
                yield event
            event = {}
        elif line.startswith(":"):
            continue
        else:
            name, _, value = line.partition(":")
            event[name] = value[1:] if value.startswith(" ") else value


def test_concurrent_first_requests_for_a_format_convert_it_once(api, finished_ply_job):
    """E57 files differ from write to write (libE57 puts fresh GUIDs in them), so two conversions
    would leave two files and two ETags. Runs before the test below asks for E57."""
    job, _ = finished_ply_job
    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(lambda _: _get_result(api, job["id"], "e57"), range(4)))
    assert {r.status_code for r in answers} == {200} and len({r.headers["etag"] for r in answers}) == 1
    made = sorted((api.storage_root / "jobs" / job["id"] / "formats").glob("*.e57"))
    assert len(made) == 1 and service_result_formats._locks == {}


def _get_result(api, job_id: str, fmt: str):
    with api.client() as c:
        return c.get(f"/v1/jobs/{job_id}/result", params={"format": fmt})


@pytest.mark.parametrize("fmt", ["ply-ascii", "las", "laz", "e57"])
def test_every_result_format_downloads_with_the_scans_colours_an_etag_and_ranges(api, finished_ply_job, tmp_path, fmt):
    job, _ = finished_ply_job
    url = f"/v1/jobs/{job['id']}/result"
    with api.client() as c:
        binary = read_scan(_saved(tmp_path / "binary.ply", c.get(url).content))
        r = c.get(url, params={"format": fmt})
        again = c.get(url, params={"format": fmt})  # from the kept conversion: the same bytes
        part = c.get(url, params={"format": fmt}, headers={"Range": "bytes=10-19"})
        cached = c.get(url, params={"format": fmt}, headers={"If-None-Match": r.headers["etag"]})
    ext = "ply" if fmt == "ply-ascii" else fmt
    assert r.status_code == 200 and f'cube-consolidated.{ext}"' in r.headers["content-disposition"]
    assert r.headers["etag"] == f'"{hashlib.sha256(r.content).hexdigest()}"' == again.headers["etag"]
    assert again.content == r.content and part.status_code == 206 and part.content == r.content[10:20]
    assert cached.status_code == 304
    got = read_scan(_saved(tmp_path / f"result.{ext}", r.content))
    assert len(got) == 3000 and np.abs(got.points - binary.points).max() < 1e-6
    if fmt == "ply-ascii":
        assert r.content.startswith(b"ply\nformat ascii 1.0")
    white = 65535 if fmt in ("las", "laz") else 255  # LAS colour is 16-bit
    red_half = got.points[:, 0] > 0.2
    assert (got.attributes["red"][red_half] == white).mean() > 0.95
    assert (got.attributes["blue"][got.points[:, 0] < -0.2] == white).mean() > 0.95


def test_an_unknown_result_format_is_refused_with_the_choices(api, finished_ply_job):
    job, _ = finished_ply_job
    with api.client() as c:
        r = c.get(f"/v1/jobs/{job['id']}/result", params={"format": "dwg"})
    assert r.status_code == 422 and "ply-ascii" in r.text and "e57" in r.text


def test_converted_results_are_kept_in_the_jobs_folder_and_go_with_its_delete(api, finished_ply_job):
    """Last in the module: it deletes the job the tests above read."""
    job, _ = finished_ply_job
    folder = api.storage_root / "jobs" / job["id"]
    with api.client() as c:
        c.get(f"/v1/jobs/{job['id']}/result", params={"format": "laz"})
        kept = sorted(p.name for p in (folder / "formats").iterdir())
        assert "result-laz.sha256" in kept and any(name.endswith(".laz") for name in kept)
        assert c.delete(f"/v1/jobs/{job['id']}").status_code == 204
    assert not folder.exists()


def _saved(path, content: bytes):
    path.write_bytes(content)
    return path
