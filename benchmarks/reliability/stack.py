"""A whole service on loopback, made of real processes that can be killed and restarted.

``redis-server`` with the compose file's persistence (AOF, fsync every
second, noeviction), ``rq worker`` processes and the API under uvicorn in its
own process, so that a load run or a chaos run can SIGKILL any of them and
start it again on the same port and data.

The parts are the tests' own, from ``harness`` (a plain package that
imports neither pytest, ``tests`` nor ``benchmarks``): the benchmarks
exercise the very stack the tests do, and tests and benchmarks never import
each other's entry points.
"""

from __future__ import annotations

from pathlib import Path

from harness.api import ApiProcess
from harness.ports import free_port
from harness.redis_server import PersistentRedis
from harness.settings import fast_settings
from harness.workers import WorkerFactory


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

    def __enter__(self) -> Stack:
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
