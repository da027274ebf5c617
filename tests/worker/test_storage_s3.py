"""S3Storage against a real S3-compatible server (SeaweedFS) on loopback.

No mocks: every call goes over HTTP to ``weed mini`` with signed requests,
so what passes here is what a worker on another machine does against MinIO
or AWS S3.  Skipped, with the reason, where the ``weed`` binary cannot run.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import subprocess
import sys
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

boto3 = pytest.importorskip("boto3", reason="S3 storage needs boto3 (pip install 'selfsample[s3]')")

from harness.s3_server import REGION, SECRET_KEY, SeaweedS3, start_seaweed  # noqa: E402
from worker.storage import StorageError, open_storage, probe_writable  # noqa: E402
from worker.storage_s3 import S3Storage  # noqa: E402


@pytest.fixture(scope="module")
def s3_server(tmp_path_factory: pytest.TempPathFactory):
    """One SeaweedFS for the module; each test gets its own bucket."""
    try:
        server = start_seaweed(tmp_path_factory.mktemp("seaweed"))
    except RuntimeError as exc:
        pytest.skip(f"SeaweedFS S3 server cannot run here: {exc}")
    yield server
    server.stop()


@pytest.fixture
def bucket(s3_server: SeaweedS3) -> str:
    name = f"t-{uuid.uuid4().hex[:12]}"
    s3_server.client().create_bucket(Bucket=name)
    return name


@pytest.fixture
def store(s3_server: SeaweedS3, bucket: str) -> S3Storage:
    return S3Storage(f"s3://{bucket}/deploy/jobs", client=s3_server.client())


@pytest.fixture
def aws_env(s3_server: SeaweedS3, monkeypatch: pytest.MonkeyPatch) -> None:
    """Only the standard AWS variables, as a worker on another machine has them."""
    for name in ("AWS_PROFILE", "AWS_ENDPOINT_URL", "AWS_SESSION_TOKEN"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("AWS_CONFIG_FILE", os.devnull)
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", os.devnull)
    for name, value in s3_server.env().items():
        monkeypatch.setenv(name, value)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_put_file_then_get_file_returns_the_same_bytes(store: S3Storage, tmp_path: Path):
    src = tmp_path / "scan.ply"
    src.write_bytes(os.urandom(200_000))
    store.put_file("job1/input.ply", src)
    dst = tmp_path / "fetched" / "input.ply"
    store.get_file("job1/input.ply", dst)
    assert _sha256(dst) == _sha256(src)
    assert store.size("job1/input.ply") == 200_000


def test_file_larger_than_the_multipart_threshold_goes_up_in_parts_intact(
    store: S3Storage, s3_server: SeaweedS3, bucket: str, tmp_path: Path
):
    src = tmp_path / "big.ply"
    src.write_bytes(os.urandom(9 * 1024 * 1024))  # boto3 switches to multipart at 8 MiB
    store.put_file("job1/result.ply", src)
    head = s3_server.client().head_object(Bucket=bucket, Key="deploy/jobs/job1/result.ply")
    assert "-" in head["ETag"], "a multipart upload's ETag carries its part count"
    dst = tmp_path / "big-back.ply"
    store.get_file("job1/result.ply", dst)
    assert _sha256(dst) == _sha256(src)


def test_keys_are_objects_under_the_url_prefix(store: S3Storage, s3_server: SeaweedS3, bucket: str):
    store.put_bytes("job7/record.json", b"{}")
    listing = s3_server.client().list_objects_v2(Bucket=bucket)
    assert [o["Key"] for o in listing["Contents"]] == ["deploy/jobs/job7/record.json"]


def test_open_read_streams_what_put_bytes_stored(store: S3Storage):
    payload = b"ply\nformat ascii 1.0\n" * 1000
    store.put_bytes("job2/curve.json", payload)
    with store.open_read("job2/curve.json") as body:
        chunks = []
        while chunk := body.read(4096):
            chunks.append(chunk)
    assert b"".join(chunks) == payload


def test_put_bytes_replaces_an_existing_object_whole(store: S3Storage):
    store.put_bytes("job2/checkpoint.pt", b"A" * 5000)
    store.put_bytes("job2/checkpoint.pt", b"B" * 10)
    with store.open_read("job2/checkpoint.pt") as body:
        assert body.read() == b"B" * 10
    assert store.size("job2/checkpoint.pt") == 10


def test_exists_follows_the_object(store: S3Storage):
    assert not store.exists("job3/result.ply")
    store.put_bytes("job3/result.ply", b"x")
    assert store.exists("job3/result.ply")
    assert not store.exists("job3"), "a prefix is not an object"


def test_missing_key_is_file_not_found_and_get_file_leaves_nothing_behind(store: S3Storage, tmp_path: Path):
    with pytest.raises(FileNotFoundError, match="job4/none.ply"):
        store.get_file("job4/none.ply", tmp_path / "out.ply")
    assert list(tmp_path.iterdir()) == [], "no partial or temporary file is left"
    with pytest.raises(FileNotFoundError):
        store.open_read("job4/none.ply")
    with pytest.raises(FileNotFoundError):
        store.size("job4/none.ply")


def test_delete_prefix_removes_the_job_but_spares_a_job_with_a_longer_id(store: S3Storage):
    store.put_bytes("job1/input.ply", b"1")
    store.put_bytes("job1/artefacts/curve.json", b"2")
    store.put_bytes("job10/input.ply", b"3")
    store.delete_prefix("job1")
    assert not store.exists("job1/input.ply")
    assert not store.exists("job1/artefacts/curve.json")
    assert store.exists("job10/input.ply")
    store.delete_prefix("job-that-never-was")  # a no-op, not an error


def test_delete_prefix_removes_more_objects_than_one_listing_page(store: S3Storage, s3_server: SeaweedS3, bucket: str):
    keys = [f"job5/chunks/{i:04d}" for i in range(1005)]  # S3 pages and deletes by 1000
    with ThreadPoolExecutor(max_workers=8) as pool:
        list(pool.map(lambda k: store.put_bytes(k, b"."), keys))
    store.delete_prefix("job5/")
    listing = s3_server.client().list_objects_v2(Bucket=bucket, Prefix="deploy/jobs/job5/")
    assert listing.get("KeyCount", 0) == 0


def test_delete_prefix_of_one_key_deletes_that_object(store: S3Storage):
    store.put_bytes("job6/result.xyz", b"0 0 0\n")
    store.delete_prefix("job6/result.xyz")
    assert not store.exists("job6/result.xyz")


@pytest.mark.parametrize("key", ["../outside", "job/../../x", "/absolute", "", "a\\b"])
def test_key_escaping_the_prefix_is_refused_before_any_request(store: S3Storage, key: str):
    with pytest.raises(ValueError, match="invalid storage key"):
        store.put_bytes(key, b"x")


def test_wrong_secret_is_a_storage_error_with_the_servers_reason(s3_server: SeaweedS3, bucket: str):
    store = S3Storage(f"s3://{bucket}", client=s3_server.client(secret_key="not-the-secret"))
    with pytest.raises(StorageError, match="SignatureDoesNotMatch"):
        store.put_bytes("job/x", b"x")


def test_missing_bucket_is_a_storage_error_naming_it(s3_server: SeaweedS3):
    store = S3Storage("s3://no-such-bucket-here/jobs", client=s3_server.client())
    with pytest.raises(StorageError, match="no-such-bucket-here"):
        store.put_bytes("job/x", b"x")


@pytest.mark.parametrize("url", ["s3://", "s3:///jobs", "s3://bucket/jobs?versioning=1", "s3://bucket/../up"])
def test_malformed_s3_url_is_a_storage_error(url: str):
    with pytest.raises(StorageError):
        S3Storage(url, client=object())


def test_open_storage_reaches_the_server_from_standard_aws_variables(aws_env: None, bucket: str):
    store = open_storage(f"s3://{bucket}/jobs")
    assert isinstance(store, S3Storage)
    probe_writable(store)  # what /readyz does
    store.put_bytes("job8/input.xyz", b"0 0 0\n")
    assert store.size("job8/input.xyz") == 6


def test_explicit_endpoint_wins_over_the_environment(
    aws_env: None, s3_server: SeaweedS3, bucket: str, monkeypatch: pytest.MonkeyPatch
):
    monkeypatch.setenv("AWS_ENDPOINT_URL_S3", "http://127.0.0.1:9")  # would be refused
    store = S3Storage(f"s3://{bucket}/jobs", endpoint_url=s3_server.endpoint_url)
    store.put_bytes("job9/input.xyz", b"1 2 3\n")
    assert store.exists("job9/input.xyz")


def test_unreachable_endpoint_is_a_storage_error_not_a_traceback(aws_env: None, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("AWS_ENDPOINT_URL_S3", "http://127.0.0.1:9")  # discard port: refused
    monkeypatch.setenv("AWS_MAX_ATTEMPTS", "1")
    store = open_storage("s3://jobs/x")
    with pytest.raises(StorageError, match="127.0.0.1:9"):
        store.exists("job/x")


def test_unknown_access_key_is_refused_by_the_server(s3_server: SeaweedS3):
    """Guards the other tests: the server checks who signs, as AWS does."""
    stranger = boto3.client(
        "s3",
        endpoint_url=s3_server.endpoint_url,
        region_name=REGION,
        aws_access_key_id="someone-else",
        aws_secret_access_key=SECRET_KEY,
    )
    with pytest.raises(Exception, match="InvalidAccessKeyId|AccessDenied"):
        stranger.list_buckets()


# -- a real job whose files live only in the bucket ------------------------------

REPO = Path(__file__).resolve().parents[2]


def _dockerfile_command(instruction: str) -> list[str]:
    """The exec-form (JSON) command of a Dockerfile instruction, e.g. CMD or HEALTHCHECK."""
    text = (REPO / "Dockerfile").read_text().replace("\\\n", " ")
    match = re.search(rf"^{instruction}\b.*?(?:CMD\s+)?(\[.*\])\s*$", text, re.M)
    assert match, f"no exec-form {instruction} in the Dockerfile"
    return json.loads(match.group(1))


def _on_loopback_port(command: list[str], port: int) -> list[str]:
    """The image's command with its listen address moved to a free loopback port,
    and its program taken from this interpreter's environment (the image's venv
    is on PATH; this one need not be activated)."""
    moved = [_program(command[0]), *command[1:]]
    moved[moved.index("--host") + 1] = "127.0.0.1"
    moved[moved.index("--port") + 1] = str(port)
    return moved


def _program(name: str) -> str:
    if name == "python":
        return sys.executable
    beside = Path(sys.executable).with_name(name)
    return str(beside) if beside.exists() else name


@pytest.mark.slow
def test_image_commands_run_a_job_whose_files_live_only_in_s3(
    aws_env: None, bucket: str, s3_server: SeaweedS3, redis_server, tmp_path: Path
):
    """The multi-machine topology in miniature, with the container's own commands:
    the Dockerfile's CMD serves the API, the standard ``rq worker`` trains, and
    they share Redis and the bucket, nothing else (each has its own scratch)."""
    import httpx
    import plyfile

    from harness.api import wait_for_state
    from harness.jobs import TINY_JOB
    from harness.ports import free_port
    from harness.settings import fast_settings, subprocess_env
    from harness.shapes import write_cube
    from harness.waiting import wait_until
    from harness.workers import WorkerFactory

    url = f"s3://{bucket}/selfsample"
    api_settings = fast_settings(tmp_path / "api-host", redis_server.url, storage_url=url)
    worker_settings = fast_settings(tmp_path / "gpu-host", redis_server.url, storage_url=url)
    port = free_port()
    api_log = tmp_path / "api.log"
    with open(api_log, "wb") as log:
        api = subprocess.Popen(
            _on_loopback_port(_dockerfile_command("CMD"), port),
            env=subprocess_env(api_settings),  # the AWS_* variables come along
            cwd=tmp_path,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    workers = WorkerFactory(worker_settings, tmp_path)
    healthcheck = [
        _program(a) if i == 0 else a.replace("127.0.0.1:8000", f"127.0.0.1:{port}")
        for i, a in enumerate(_dockerfile_command("HEALTHCHECK"))
    ]
    assert any(f"127.0.0.1:{port}/healthz" in a for a in healthcheck), healthcheck

    def healthy_or_exited() -> bool:
        if api.poll() is not None:
            return True
        return subprocess.run(healthcheck, capture_output=True).returncode == 0

    try:
        wait_until(healthy_or_exited, 60, interval=0.5, what="the image's HEALTHCHECK to pass")
        assert api.poll() is None, api_log.read_text()
        workers.start()  # `rq worker -c worker.rqconfig -w worker.rqworker.Worker`
        scan = write_cube(tmp_path / "cube.ply")
        headers = {"X-API-Key": "test-key"}
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=30) as c:
            assert c.get("/readyz").json()["storage"] is True
            r = c.post("/v1/jobs", files={"file": ("cube.ply", scan.read_bytes())}, data=TINY_JOB)
            assert r.status_code == 202, r.text
            job = wait_for_state(c, r.json()["id"], {"succeeded", "failed", "canceled"})
            assert job["state"] == "succeeded", (job, workers.started[0].log()[-3000:])
            result = c.get(f"/v1/jobs/{job['id']}/result", params={"format": "ply"})
            etag = f'"{hashlib.sha256(result.content).hexdigest()}"'
            assert result.headers["etag"] == etag, "S3 downloads carry the worker's checksum too"
            assert result.headers["accept-ranges"] == "none"
            again = c.get(f"/v1/jobs/{job['id']}/result", headers={"If-None-Match": etag})
            assert again.status_code == 304 and again.content == b""
        assert result.status_code == 200
        assert len(plyfile.PlyData.read(io.BytesIO(result.content))["vertex"]) == 3000

        prefix = f"selfsample/jobs/{job['id']}/"
        listing = s3_server.client().list_objects_v2(Bucket=bucket, Prefix=prefix)
        stored = {o["Key"].removeprefix(prefix): o["Size"] for o in listing["Contents"]}
        assert stored.get("input.ply") == scan.stat().st_size, "the upload went to the bucket"
        assert {"result.ply", "result.xyz", "labels.ply", "curve.json"} <= set(stored)
        assert stored["result.ply"] == len(result.content), "the download came from the bucket"
        assert "checkpoint.pt" not in stored, "a finished job's checkpoint is cleaned up"
        assert not list(tmp_path.rglob("result.ply")), "no job file is left on a local disk"
    finally:
        workers.stop_all()
        api.terminate()
        api.wait(15)
