"""A live API: ``create_app`` served by uvicorn on a loopback port, spoken to over real HTTP."""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import httpx
import pytest
import uvicorn

from tests.conftest import free_port, wait_until


@dataclass
class LiveAPI:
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
    """``create_app(settings)`` (or an ``app`` made from it) on a free loopback port."""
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


@pytest.fixture(scope="module")
def api(service_settings) -> Iterator[LiveAPI]:
    live = serve_app(service_settings)
    yield live
    stop_app(live)


def wait_for_state(client: httpx.Client, job_id: str, states: set[str], timeout: float = 120) -> dict:
    def done():
        job = client.get(f"/v1/jobs/{job_id}").json()
        return job if job["state"] in states else None

    return wait_until(done, timeout, interval=0.2, what=f"job {job_id} to reach {states}")
