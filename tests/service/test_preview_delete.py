"""A preview built while its job is deleted leaves nothing behind: real API over HTTP, real Redis, local storage.

The preview route caches what it builds in the job's storage folder. DELETE
removes the record, then the folder; a preview request that read the record
before the DELETE and writes its cache after used to leave
``jobs/<id>/preview/`` behind for good. No worker runs here: a queued job's
input preview is cached too, and a queued job can be deleted.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from harness.api import LiveAPI, serve_app, stop_app
from harness.jobs import TINY_JOB
from harness.shapes import write_cube
from service.app import create_app
from service.routes import preview
from worker.storage import Storage


class HookedStorage:
    """The app's storage, calling ``before_cache`` once before the first preview cache write."""

    def __init__(self, inner: Storage) -> None:
        self.inner = inner
        self.before_cache: Callable[[], None] | None = None

    def put_bytes(self, key: str, data: bytes) -> None:
        if "/preview/" in key and self.before_cache is not None:
            hook, self.before_cache = self.before_cache, None
            hook()
        self.inner.put_bytes(key, data)

    def __getattr__(self, name: str):
        return getattr(self.inner, name)


@pytest.fixture(scope="module")
def hooked(service_settings) -> Iterator[tuple[LiveAPI, HookedStorage]]:
    app = create_app(service_settings)
    storage = HookedStorage(app.state.services.storage)
    app.state.services.storage = storage
    live = serve_app(service_settings, app)
    yield live, storage
    stop_app(live)


def _queued_job(live: LiveAPI, tmp_path: Path) -> str:
    scan = write_cube(tmp_path / "cube.ply").read_bytes()
    with live.client() as c:
        r = c.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB)
        assert r.status_code == 202, r.text
        return r.json()["id"]


def _delete(live: LiveAPI, job_id: str) -> None:
    """DELETE over HTTP from inside the preview request: the race, made certain."""
    with httpx.Client(base_url=live.url, headers={"X-API-Key": "test-key"}, timeout=30) as c:
        assert c.delete(f"/v1/jobs/{job_id}").status_code == 204


def _files_left(live: LiveAPI, job_id: str) -> list[str]:
    folder = live.storage_root / "jobs" / job_id
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


def test_a_delete_between_the_check_and_the_cache_write_leaves_no_preview(hooked, tmp_path):
    live, storage = hooked
    job_id = _queued_job(live, tmp_path)
    storage.before_cache = lambda: _delete(live, job_id)
    with live.client() as c:
        r = c.get(f"/v1/jobs/{job_id}/preview", params={"which": "input", "max_points": 100})
        assert r.status_code == 200 and int(r.headers["X-Point-Count"]) == 100
        assert c.get(f"/v1/jobs/{job_id}").status_code == 404
    assert storage.before_cache is None, "the DELETE ran just before the cache was written"
    assert _files_left(live, job_id) == [], "a preview cache outlived its job"


def test_a_delete_while_the_preview_is_built_leaves_no_preview(hooked, tmp_path, monkeypatch):
    live, _ = hooked
    job_id = _queued_job(live, tmp_path)
    build = preview.input_preview

    def build_then_delete(*args, **kwargs):
        made = build(*args, **kwargs)
        _delete(live, job_id)
        return made

    monkeypatch.setattr(preview, "input_preview", build_then_delete)
    with live.client() as c:
        r = c.get(f"/v1/jobs/{job_id}/preview", params={"which": "input", "max_points": 100})
        assert r.status_code == 200
    assert _files_left(live, job_id) == [], "a preview cache outlived its job"


def test_a_preview_of_a_live_job_is_still_cached(hooked, tmp_path):
    """The control: without a DELETE the cache is written (so the tests above see a real write)."""
    live, _ = hooked
    job_id = _queued_job(live, tmp_path)
    with live.client() as c:
        assert c.get(f"/v1/jobs/{job_id}/preview", params={"which": "input", "max_points": 100}).status_code == 200
        assert "preview/input-raw-100.bin" in _files_left(live, job_id)
        assert c.delete(f"/v1/jobs/{job_id}").status_code == 204
    assert _files_left(live, job_id) == []
