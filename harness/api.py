"""The API under test, spoken to over real HTTP on loopback.

Two ways to run it: :func:`serve_app` serves ``create_app`` with uvicorn in a
thread of the test process (fast; the app's state is the test's), and
:class:`ApiProcess` runs ``uvicorn --factory service.app:create_app`` in its
own process, configured by the environment as in a deployment, so a test or
a benchmark can SIGKILL it and start it again on the same port and data.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import httpx
import uvicorn

from harness.ports import free_port
from harness.settings import subprocess_env
from harness.waiting import wait_until


@dataclass
class LiveAPI:
    """``create_app(settings)`` under uvicorn in a daemon thread."""

    url: str
    settings: object
    server: uvicorn.Server
    thread: threading.Thread

    def client(self, key: str | None = "test-key", **kwargs) -> httpx.Client:
        headers = {"X-API-Key": key} if key else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=30, **kwargs)

    @property
    def storage_root(self) -> Path:
        return Path(self.settings.storage_url)

    @property
    def staging_dir(self) -> Path:
        return Path(self.settings.work_dir) / "uploads"


def serve_app(settings, app=None) -> LiveAPI:
    """``create_app(settings)`` (or an ``app`` made from it) on a free loopback port, once uvicorn has started."""
    from service.app import create_app

    port = free_port()
    config = uvicorn.Config(app or create_app(settings), host="127.0.0.1", port=port, log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_until(lambda: server.started, 20, what="uvicorn to start")
    return LiveAPI(f"http://127.0.0.1:{port}", settings, server, thread)


def stop_app(api: LiveAPI) -> None:
    api.server.should_exit = True
    api.thread.join(10)


def wait_for_state(client: httpx.Client, job_id: str, states: set[str], timeout: float = 120) -> dict:
    """The job's record once its state is one of ``states``."""

    def done():
        job = client.get(f"/v1/jobs/{job_id}").json()
        return job if job["state"] in states else None

    return wait_until(done, timeout, interval=0.2, what=f"job {job_id} to reach {states}")


@dataclass
class ApiProcess:
    """``uvicorn --factory service.app:create_app`` in a subprocess, configured by the environment."""

    settings: object
    port: int
    log_path: Path
    proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def client(self, key: str | None = "test-key", **kwargs) -> httpx.Client:
        headers = {"X-API-Key": key} if key else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=30, **kwargs)

    def start(self) -> None:
        with open(self.log_path, "ab") as log:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "uvicorn",
                    "--factory",
                    "service.app:create_app",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    str(self.port),
                    "--log-level",
                    "warning",
                ],
                env=subprocess_env(self.settings),
                stdout=log,
                stderr=subprocess.STDOUT,
                cwd=self.log_path.parent,
                start_new_session=True,
            )
        wait_until(self._healthy, 60, what="the API to answer /healthz")

    def _healthy(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"the API exited: {self.log_path.read_text(errors='replace')[-2000:]}")
        try:
            return httpx.get(self.url + "/healthz", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)


def api_process(settings, directory: Path) -> ApiProcess:
    """An API subprocess for ``settings`` on a free port, logging to ``directory`` (not started)."""
    return ApiProcess(settings, free_port(), directory / "api.log")
