"""A whole service on loopback, made of real processes that can be killed and restarted.

``redis-server`` with the compose file's persistence (AOF, fsync every
second, noeviction), ``rq worker`` processes (the tests' :class:`WorkerFactory`)
and the API under uvicorn in its own process, so that a fault test or a load
run can SIGKILL any of them and start it again on the same port and data.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import httpx
from redis import Redis

from tests.conftest import WorkerFactory, fast_settings, free_port, redis_server_binary, subprocess_env, wait_until

REDIS_PERSISTENCE = ["--appendonly", "yes", "--appendfsync", "everysec", "--maxmemory-policy", "noeviction"]
"""What docker-compose.yml runs Redis with."""


def _pings(conn: Redis) -> bool:
    try:
        return bool(conn.ping())
    except Exception:
        return False


@dataclass
class PersistentRedis:
    """A redis-server with AOF on a fixed port and folder, so a restart finds its data."""

    directory: Path
    port: int
    proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def client(self) -> Redis:
        return Redis(host="127.0.0.1", port=self.port)

    def start(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [redis_server_binary(), "--port", str(self.port), "--bind", "127.0.0.1",
             "--dir", str(self.directory), "--save", "", *REDIS_PERSISTENCE],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        wait_until(lambda: _pings(self.client()), 20, what="redis-server to answer")
        # Loading the AOF: PING answers LOADING errors until it is done, so ping() above waits.

    def stop(self, sig: int = signal.SIGTERM) -> None:
        """SIGTERM: what `docker restart` sends (Redis flushes the AOF); SIGKILL: a crash."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(sig)
        self.proc.wait(20)

    def restart(self, sig: int = signal.SIGTERM, down_seconds: float = 0.0) -> None:
        import time

        self.stop(sig)
        time.sleep(down_seconds)
        self.start()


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
                [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app",
                 "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning"],
                env=subprocess_env(self.settings), stdout=log, stderr=subprocess.STDOUT,
                cwd=self.log_path.parent, start_new_session=True,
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


class Stack:
    """Redis (AOF) + settings + a worker factory (+ the API when ``api=True``), torn down on exit."""

    def __init__(self, root: Path, *, workers: int = 1, api: bool = False, **overrides) -> None:
        self.root = root
        self.redis = PersistentRedis(root / "redis", free_port())
        self.settings = None
        self.workers: WorkerFactory | None = None
        self.api: ApiProcess | None = None
        self._n_workers = workers
        self._want_api = api
        self._overrides = overrides

    def __enter__(self) -> "Stack":
        self.redis.start()
        self.settings = fast_settings(self.root, self.redis.url, **self._overrides)
        logs = self.root / "logs"
        logs.mkdir(exist_ok=True)
        self.workers = WorkerFactory(self.settings, logs)
        for _ in range(self._n_workers):
            self.workers.start()
        if self._want_api:
            self.api = ApiProcess(self.settings, free_port(), logs / "api.log")
            self.api.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.api is not None:
            self.api.stop()
        if self.workers is not None:
            self.workers.stop_all()
        self.redis.stop()
