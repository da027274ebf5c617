"""Fixtures for the fault, hostile-input, contract and security tests.

They reuse the shared ones (a real redis-server on a free port, real
``rq worker`` processes, uvicorn on a free port) and add what faults need:
a Redis with the compose file's AOF persistence that can be restarted on the
same port and data, and an API in its own process that can be killed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import pytest

from benchmarks.reliability.stack import ApiProcess, PersistentRedis
from tests.conftest import free_port
from tests.service.conftest import api, serve_app, stop_app, wait_for_state  # noqa: F401  (fixtures)


@pytest.fixture(scope="module")
def persistent_redis(tmp_path_factory) -> Iterator[PersistentRedis]:
    server = PersistentRedis(tmp_path_factory.mktemp("redis-aof"), free_port())
    server.start()
    yield server
    server.stop()


def api_process(settings, directory: Path) -> ApiProcess:
    """An API subprocess for ``settings`` (not started)."""
    return ApiProcess(settings, free_port(), directory / "api.log")


def tree(*roots: Path) -> list[str]:
    """Every file under ``roots`` (relative names), for before/after comparisons."""
    found = []
    for root in roots:
        if root.exists():
            found += sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    return found
