"""Fixtures for the fault, hostile-input, contract and security tests.

They reuse the shared ones (a real redis-server on a free port, real
``rq worker`` processes, uvicorn on a free port) and add what faults need:
a Redis with the compose file's AOF persistence that can be restarted on the
same port and data. An API in its own process that can be killed is
``harness.api.api_process``.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness.ports import free_port
from harness.redis_server import PersistentRedis
from tests.service.conftest import api  # noqa: F401  (the fixture, for these modules too)


@pytest.fixture(scope="module")
def persistent_redis(tmp_path_factory) -> Iterator[PersistentRedis]:
    server = PersistentRedis(tmp_path_factory.mktemp("redis-aof"), free_port())
    server.start()
    yield server
    server.stop()
