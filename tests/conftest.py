"""Shared fixtures: a real redis-server and real ``rq worker`` processes.

The machine may run its own Redis on 6379; tests never touch it. Each test
module gets its own redis-server on a free loopback port (which binary:
``harness/redis_server.py``), with no persistence. Workers are the
standard ``rq worker`` command line in subprocesses, with the service's
worker class and the test's settings in their environment.

The helpers behind these fixtures (ports, waiting, Redis, workers, settings,
shapes, tiny jobs) are plain code in the top-level ``harness/`` package;
import them from there, not from a conftest.
"""

from __future__ import annotations

import os

# Before anything imports torch: see selfsample/__init__.py.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
from collections.abc import Iterator

import pytest

from harness.redis_server import RedisServer, start_redis
from harness.settings import fast_settings
from harness.workers import WorkerFactory


@pytest.fixture(scope="module")
def redis_server(tmp_path_factory) -> Iterator[RedisServer]:
    server = start_redis(tmp_path_factory.mktemp("redis"))
    yield server
    server.proc.terminate()
    server.proc.wait(10)


@pytest.fixture(scope="module")
def workers(service_settings, tmp_path_factory) -> Iterator[WorkerFactory]:
    """Start ``rq worker`` processes for the module's settings; all stopped at the end."""
    factory = WorkerFactory(service_settings, tmp_path_factory.mktemp("workers"))
    yield factory
    factory.stop_all()


@pytest.fixture(scope="module")
def service_settings(redis_server, tmp_path_factory):
    return fast_settings(tmp_path_factory.mktemp("service"), redis_server.url)
