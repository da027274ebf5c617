"""Who gets in and how much they may take: keys, ids, names, CORS and limits.

Real HTTP to the app under uvicorn; limits are checked on apps served with
their own settings (a small point limit, two active jobs per key).
"""

from __future__ import annotations

import statistics
import tempfile
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from harness.api import serve_app, stop_app
from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import cube_points, write_cube
from selfsample.io import write_scan
from service.auth import key_id, matches_any

PUBLIC = {("get", "/healthz"), ("get", "/readyz"), ("get", "/metrics"), ("get", "/dashboard/params.json")}
"""Probes and the form's field list: load balancers and Prometheus hold no key, and none shows job data."""

NEAR_MISSES = ["", "test-ke", "test_key", "TEST-KEY", "test-keyx", "test-kez", "dGVzdC1rZXk="]
"""Wrong by a byte, by case, by a prefix, base64 of the key (HTTP trims surrounding whitespace itself)."""


@pytest.fixture(scope="module")
def operations(api):
    schema = httpx.get(api.url + "/openapi.json").json()
    return [(method, path) for path, ops in schema["paths"].items() for method in ops]


def _request(api, method: str, path: str, key: str | None):
    url = path.replace("{job_id}", uuid.uuid4().hex).replace("{name}", "curve")
    headers = {"X-API-Key": key} if key is not None else {}
    return httpx.request(method, api.url + url, headers=headers, timeout=30)


def test_every_endpoint_but_the_probes_needs_a_valid_key(api, operations):
    open_ops = set()
    for method, path in operations:
        responses = [_request(api, method, path, key) for key in (None, *NEAR_MISSES)]
        if all(r.status_code == 401 for r in responses):
            assert all("API key" in r.json()["detail"] for r in responses)
            continue
        open_ops.add((method, path))
    assert open_ops == PUBLIC
    assert len(operations) > len(PUBLIC) + 8, "every /v1 operation was tried"


def test_probes_and_metrics_show_no_job_data(api):
    with api.client() as c:
        job = c.post("/v1/jobs", files={"file": ("secret-scan-name.ply", write_cube_bytes())}, data=TINY_JOB).json()
        try:
            for path in ("/healthz", "/readyz", "/metrics"):
                text = httpx.get(api.url + path).text
                assert job["id"] not in text and "secret-scan-name" not in text and "test-key" not in text
        finally:
            c.delete(f"/v1/jobs/{job['id']}")


def write_cube_bytes() -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        return write_scan(Path(tmp) / "c.ply", cube_points(500)).read_bytes()


def _median_seconds(fn, candidate: bytes | str, rounds: int = 60) -> float:
    times = []
    for _ in range(rounds):
        started = time.perf_counter()
        fn(candidate)
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def test_key_comparison_takes_the_same_time_however_much_of_a_guess_is_right():
    """A 4 MiB key makes a short-circuiting compare 1000x faster on an early mismatch;
    the service's compare must not care where the first wrong byte is."""
    key = "k" * (4 * 2**20)
    early, late = "x" + key[1:], key[:-1] + "x"
    naive = lambda c: c in [key]  # noqa: E731  (the control: a plain == stops at the first difference)
    ours = lambda c: matches_any(c, [key, "other-key"])  # noqa: E731
    control = _median_seconds(naive, late) / _median_seconds(naive, early)
    assert control > 5, "the measurement can see an early exit"
    ratio = _median_seconds(ours, late) / _median_seconds(ours, early)
    assert 0.5 < ratio < 2, f"matches_any is {ratio:.1f}x slower for a late mismatch"


def test_job_ids_are_random_128_bit_uuids_and_unknown_ids_reveal_nothing(api):
    with api.client() as c:
        ids = []
        for _ in range(12):
            r = c.post("/v1/jobs", files={"file": ("c.ply", write_cube_bytes())}, data=TINY_JOB)
            ids.append(r.json()["id"])
        for job_id in ids:
            c.delete(f"/v1/jobs/{job_id}")
        assert len(set(ids)) == len(ids)
        assert all(uuid.UUID(i).version == 4 for i in ids), "uuid4: 122 random bits from os.urandom"
        assert ids != sorted(ids), "not ordered by time"
        for probe in ("..", "%2e%2e", "..%2F..%2Fetc%2Fpasswd", "jobs", ids[0][:-1] + "0", "*", "0" * 32):
            for suffix in ("", "/result", "/events", "/artifacts/curve"):
                r = c.get(f"/v1/jobs/{probe}{suffix}")
                assert r.status_code in (404, 405, 422), (probe, suffix, r.status_code)
                assert "storage" not in r.text and "/tmp" not in r.text


def test_keys_are_never_stored_only_their_hash(api, redis_server):
    with api.client() as c:
        job = c.post(
            "/v1/jobs",
            files={"file": ("c.ply", write_cube_bytes())},
            data=TINY_JOB,
            headers={"Idempotency-Key": "retry-1"},
        ).json()
        conn = redis_server.client()
        try:
            dump = b" ".join(
                k
                + b" "
                + (b" ".join(v for kv in conn.hgetall(k).items() for v in kv) if conn.type(k) == b"hash" else b"")
                for k in conn.keys("*")
            )
            assert b"test-key" not in dump
            assert key_id("test-key").encode() in dump, "the owner is recorded by its key id"
        finally:
            c.delete(f"/v1/jobs/{job['id']}")


def test_cors_is_closed_by_default(api):
    evil = {"Origin": "https://evil.example"}
    preflight = httpx.options(
        api.url + "/v1/jobs",
        headers={**evil, "Access-Control-Request-Method": "POST", "Access-Control-Request-Headers": "x-api-key"},
    )
    assert "access-control-allow-origin" not in preflight.headers
    for path in ("/healthz", "/v1/jobs"):
        r = httpx.get(api.url + path, headers={**evil, "X-API-Key": "test-key"})
        assert "access-control-allow-origin" not in r.headers


def test_cors_opens_only_to_the_configured_origins(redis_server, tmp_path):
    settings = fast_settings(tmp_path, redis_server.url, cors_origins="https://station.example")
    live = serve_app(settings)
    try:
        ok = httpx.options(
            live.url + "/v1/jobs",
            headers={
                "Origin": "https://station.example",
                "Access-Control-Request-Method": "POST",
                "Access-Control-Request-Headers": "x-api-key",
            },
        )
        assert ok.headers.get("access-control-allow-origin") == "https://station.example"
        other = httpx.get(live.url + "/v1/jobs", headers={"Origin": "https://evil.example", "X-API-Key": "test-key"})
        assert "access-control-allow-origin" not in other.headers
    finally:
        stop_app(live)


@pytest.fixture(scope="module")
def limited(redis_server, tmp_path_factory):
    """An app with small limits: 64 KiB uploads, 1000 points, two active jobs per key."""
    settings = fast_settings(
        tmp_path_factory.mktemp("limited"),
        redis_server.url,
        queue_name="limited",
        redis_prefix="limited",
        api_keys="key-a,key-b",
        max_upload_bytes=64 * 1024,
        max_points=1000,
        max_active_jobs_per_key=2,
    )
    live = serve_app(settings)
    yield live
    stop_app(live)


def _scan(tmp_path, n: int) -> bytes:
    return write_cube(tmp_path / f"c{n}.ply", n).read_bytes()


def test_upload_larger_than_the_limit_is_refused_with_413_even_without_a_length(limited, tmp_path):
    big = b"0 0 0\n" * 20_000  # 120 KB
    with limited.client("key-a") as c:
        declared = c.post("/v1/jobs", files={"file": ("big.xyz", big)}, data=TINY_JOB)
        assert declared.status_code == 413

        def chunks():
            body, _ = _multipart(big)
            for i in range(0, len(body), 8192):
                yield body[i : i + 8192]

        streamed = c.post("/v1/jobs", content=chunks(), headers={"Content-Type": _multipart(big)[1]})
        assert streamed.status_code == 413 and "limit" in streamed.json()["detail"]
        assert c.get("/v1/jobs").json()["total"] == 0


def _multipart(content: bytes):
    from benchmarks.reliability.corpus import multipart

    return multipart({k.encode(): v.encode() for k, v in TINY_JOB.items()}, b"big.xyz", content)


def test_scan_with_more_points_than_the_limit_is_refused_with_422(limited, tmp_path):
    with limited.client("key-a") as c:
        r = c.post("/v1/jobs", files={"file": ("c.ply", _scan(tmp_path, 1500))}, data=TINY_JOB)
        assert r.status_code == 422 and "maximum of 1000" in r.text


def test_each_key_may_have_only_so_many_active_jobs(limited, tmp_path):
    scan = _scan(tmp_path, 800)
    with limited.client("key-a") as a, limited.client("key-b") as b:
        first = [a.post("/v1/jobs", files={"file": ("c.ply", scan)}, data=TINY_JOB) for _ in range(2)]
        assert [r.status_code for r in first] == [202, 202]
        refused = a.post("/v1/jobs", files={"file": ("c.ply", scan)}, data=TINY_JOB)
        assert refused.status_code == 429 and refused.headers["Retry-After"]
        assert "2 queued or running jobs" in refused.json()["detail"]
        assert b.post("/v1/jobs", files={"file": ("c.ply", scan)}, data=TINY_JOB).status_code == 202
        assert a.post(f"/v1/jobs/{first[0].json()['id']}/cancel").json()["state"] == "canceled"
        again = a.post("/v1/jobs", files={"file": ("c.ply", scan)}, data=TINY_JOB)
        assert again.status_code == 202, "a finished job frees its slot"
        a.delete(f"/v1/jobs/{first[1].json()['id']}")
        assert a.post("/v1/jobs", files={"file": ("c.ply", scan)}, data=TINY_JOB).status_code == 202, (
            "a deleted job frees its slot"
        )
        for job in a.get("/v1/jobs", params={"limit": 500}).json()["items"]:
            a.post(f"/v1/jobs/{job['id']}/cancel")


def test_concurrent_uploads_cannot_overshoot_the_per_key_limit(limited, tmp_path):
    scan = _scan(tmp_path, 800)

    def submit(_):
        with limited.client("key-a") as c:
            return c.post("/v1/jobs", files={"file": ("c.ply", scan)}, data=TINY_JOB)

    with ThreadPoolExecutor(8) as pool:
        codes = sorted(r.status_code for r in pool.map(submit, range(8)))
    assert codes == [202, 202] + [429] * 6
    with limited.client("key-a") as c:
        for job in c.get("/v1/jobs", params={"state": "queued", "limit": 500}).json()["items"]:
            c.post(f"/v1/jobs/{job['id']}/cancel")
