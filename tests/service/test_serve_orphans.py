"""A ``selfsample serve`` killed with SIGKILL leaves nothing running: no Redis, no worker, no job.

Real processes throughout: ``serve`` with its embedded redis-server, one
``rq worker`` and, while a job trains, that worker's job process. serve
gets SIGKILL (no clean-up code runs); every process it started must be gone
within 5 s, and a new ``serve`` must start on the same port and data folder.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from harness.jobs import LONG_JOB
from harness.ports import free_port
from harness.settings import fast_settings, subprocess_env
from harness.shapes import write_cube
from harness.waiting import wait_until
from worker import lifeline

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not lifeline.available(), reason="PR_SET_PDEATHSIG is Linux's"),
]


def _parents() -> dict[int, int]:
    """pid -> parent pid of every process, from /proc."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            found[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
    return found


def descendants(pid: int) -> set[int]:
    parents = _parents()
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def alive(pid: int) -> bool:
    """Running, not merely a zombie waiting for a reaper (a container's init may never reap)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def start_serve(port: int, env: dict[str, str], tmp: Path, log_name: str) -> subprocess.Popen:
    with open(tmp / log_name, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--workers", "1"],
            env=env,
            cwd=tmp,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    url = f"http://127.0.0.1:{port}"

    def ready() -> bool:
        try:
            return httpx.get(f"{url}/readyz", timeout=2).json()["workers"] >= 1
        except Exception:
            assert proc.poll() is None, (tmp / log_name).read_text()
            return False

    wait_until(ready, 90, interval=0.3, what="selfsample serve to be ready")
    return proc


def test_sigkilled_serve_takes_redis_workers_and_jobs_with_it(tmp_path):
    settings = fast_settings(tmp_path, redis_url=None, api_keys="station-key")
    env = subprocess_env(settings)
    port = free_port()
    serve = start_serve(port, env, tmp_path, "serve-1.log")
    url = f"http://127.0.0.1:{port}"
    with httpx.Client(base_url=url, headers={"X-API-Key": "station-key"}, timeout=30) as c:
        scan = write_cube(tmp_path / "cube.ply").read_bytes()
        job = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=LONG_JOB).json()
        wait_until(lambda: c.get(f"/v1/jobs/{job['id']}").json()["state"] == "training", 120, what="training")
    started = descendants(serve.pid)
    assert len(started) >= 3, "redis-server, the worker and its job process"  # serve's own helpers too

    serve.send_signal(signal.SIGKILL)
    serve.wait(10)
    killed_at = time.monotonic()
    wait_until(lambda: not any(alive(p) for p in started), 5, interval=0.1, what="serve's children to die with it")
    assert time.monotonic() - killed_at < 5

    again = start_serve(port, env, tmp_path, "serve-2.log")  # same port, same data folder
    try:
        assert httpx.get(f"{url}/healthz", timeout=5).status_code == 200
    finally:
        again.send_signal(signal.SIGTERM)
        try:
            again.wait(60)
        except subprocess.TimeoutExpired:
            again.kill()
            for pid in descendants(again.pid):
                os.kill(pid, signal.SIGKILL)
