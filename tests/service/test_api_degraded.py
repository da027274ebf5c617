"""With Redis gone the API says so (503 with a reason), stays alive, and keeps no upload."""

from __future__ import annotations

import os

import pytest

from harness.api import serve_app, stop_app
from harness.jobs import TINY_JOB
from harness.ports import free_port
from harness.settings import fast_settings
from harness.shapes import write_cube


@pytest.fixture(scope="module")
def api_without_redis(tmp_path_factory):
    settings = fast_settings(tmp_path_factory.mktemp("noredis"), f"redis://127.0.0.1:{free_port()}/0")
    live = serve_app(settings)
    yield live
    stop_app(live)


def test_health_is_up_but_ready_is_503_naming_redis(api_without_redis):
    with api_without_redis.client(key=None) as c:
        assert c.get("/healthz").status_code == 200
        ready = c.get("/readyz")
    assert ready.status_code == 503
    assert ready.json()["redis"] is False and ready.json()["storage"] is True
    assert any(p.startswith("redis:") for p in ready.json()["problems"])


def test_job_routes_answer_503_with_a_reason_and_keep_no_upload(api_without_redis, tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    with api_without_redis.client() as c:
        listing = c.get("/v1/jobs")
        posted = c.post("/v1/jobs", files={"file": ("cube.ply", scan.read_bytes())}, data=TINY_JOB)
        assert c.get("/metrics").status_code == 200
    assert listing.status_code == 503 and "Redis" in listing.json()["detail"]
    assert posted.status_code == 503 and "Redis" in posted.json()["detail"]
    assert listing.headers["content-type"] == "application/problem+json"
    assert listing.json()["status"] == 503 and listing.json()["title"] == "Service Unavailable"
    staging = api_without_redis.staging_dir
    assert not staging.exists() or os.listdir(staging) == []
    jobs = api_without_redis.storage_root / "jobs"
    assert not jobs.exists() or os.listdir(jobs) == []


def test_app_refuses_to_start_without_keys_unless_anonymous_is_allowed(tmp_path):
    from service.app import ConfigError, create_app

    with pytest.raises(ConfigError, match="SELFSAMPLE_API_KEYS"):
        create_app(fast_settings(tmp_path, "redis://127.0.0.1:1/0", api_keys=""))
    create_app(fast_settings(tmp_path, "redis://127.0.0.1:1/0", api_keys="", allow_anonymous=True))
    with pytest.raises(ConfigError, match="SELFSAMPLE_REDIS_URL"):
        create_app(fast_settings(tmp_path, None))


def test_api_process_never_imports_torch(tmp_path):
    """The API only queues work; importing torch there would cost memory and start-up time."""
    import subprocess
    import sys

    from harness import REPO

    code = (
        "import sys\n"
        "from service.app import create_app\n"
        "from worker.settings import Settings\n"
        f"create_app(Settings(redis_url='redis://127.0.0.1:1/0', api_keys='k', storage_url={str(tmp_path)!r},"
        f" work_dir={str(tmp_path)!r}))\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
