"""A full storage disk: uploads and jobs get a clear error, and nothing stored is corrupted.

The storage lives on a small tmpfs mounted for this module (the machine runs
tests as root; elsewhere the module is skipped, saying why). A filler file
takes the space away and gives it back.
"""

from __future__ import annotations

import errno
import hashlib
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from harness.api import serve_app, stop_app, wait_for_state
from harness.files import tree
from harness.jobs import TINY_JOB
from harness.settings import fast_settings
from harness.shapes import write_cube
from harness.workers import WorkerFactory

pytestmark = pytest.mark.slow

MOUNT_BYTES = 8 * 1024 * 1024


@pytest.fixture(scope="module")
def small_disk(tmp_path_factory) -> Iterator[Path]:
    mount = tmp_path_factory.mktemp("small-disk")
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={MOUNT_BYTES}", "tmpfs", str(mount)], capture_output=True, text=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here (needs root): {done.stderr.strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


class Filler:
    """Takes a disk's free space away, leaving ``free`` bytes, and gives it back."""

    def __init__(self, disk: Path) -> None:
        self.path = disk / "filler"

    def leave(self, free: int) -> None:
        self.release()
        with open(self.path, "wb") as out:
            try:
                while True:
                    out.write(b"\0" * 65536)
                    out.flush()
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
        size = self.path.stat().st_size
        with open(self.path, "r+b") as out:
            out.truncate(max(0, size - free))

    def release(self) -> None:
        self.path.unlink(missing_ok=True)


@pytest.fixture(scope="module")
def service_settings(redis_server, small_disk, tmp_path_factory):
    """Storage on the small disk; the API's staging and the worker's scratch on the big one."""
    local = tmp_path_factory.mktemp("big-disk")
    return fast_settings(local, redis_server.url, storage_url=str(small_disk / "storage"))


@pytest.fixture(scope="module")
def live(service_settings, tmp_path_factory):
    api = serve_app(service_settings)
    workers = WorkerFactory(service_settings, tmp_path_factory.mktemp("workers"))
    workers.start()
    yield api
    workers.stop_all()
    stop_app(api)


def _digests(root: Path) -> dict[str, str]:
    return {name: hashlib.sha256((root / name).read_bytes()).hexdigest() for name in tree(root)}


def _submit(client, scan: bytes):
    return client.post("/v1/jobs", files={"file": ("cube.ply", scan)}, data=TINY_JOB)


def test_full_storage_refuses_uploads_and_fails_jobs_clearly_without_corruption(live, small_disk, tmp_path):
    filler = Filler(small_disk)
    storage = Path(live.settings.storage_url)
    scan = write_cube(tmp_path / "cube.ply").read_bytes()
    with live.client() as c:
        before = _submit(c, scan).json()["id"]
        assert wait_for_state(c, before, {"succeeded", "failed"})["state"] == "succeeded"
        kept = _digests(storage)
        try:
            # 1. no room at all: the upload is refused with 507, nothing is created
            filler.leave(0)
            total = c.get("/v1/jobs").json()["total"]
            refused = _submit(c, scan)
            assert refused.status_code == 507, refused.text
            assert "storage is full" in refused.json()["detail"]
            assert c.get("/v1/jobs").json()["total"] == total
            ready = c.get("/readyz")
            assert ready.status_code == 503 and not ready.json()["storage"]

            # 2. room for the input but not the results: the job fails and says why
            filler.leave(len(scan) + 16 * 1024)
            job = _submit(c, scan)
            assert job.status_code == 202, job.text
            failed = wait_for_state(c, job.json()["id"], {"succeeded", "failed"})
            assert failed["state"] == "failed"
            assert "storage is full" in failed["error"] and "internal error" not in failed["error"]
            assert c.get(f"/v1/jobs/{failed['id']}/result").status_code == 409
            job_dir = storage / "jobs" / failed["id"]
            assert sorted(tree(job_dir)) == ["input.ply"], "no partial result or temporary is left"
            assert (job_dir / "input.ply").read_bytes() == scan
        finally:
            filler.release()

        # 3. space is back: jobs run again, and nothing stored before was touched
        after = _submit(c, scan).json()["id"]
        assert wait_for_state(c, after, {"succeeded", "failed"})["state"] == "succeeded"
        assert c.get("/readyz").json()["storage"]
    current = _digests(storage)
    assert {k: current[k] for k in kept} == kept


def test_full_staging_disk_refuses_uploads_with_507(redis_server, small_disk, tmp_path):
    """The API's own staging folder on the full disk: 507 before anything is parsed or queued."""
    settings = fast_settings(small_disk / "staging-case", redis_server.url, queue_name="staging-case")
    api = serve_app(settings)
    filler = Filler(small_disk)
    try:
        with api.client() as c:
            total = c.get("/v1/jobs").json()["total"]
            filler.leave(0)
            r = _submit(c, write_cube(tmp_path / "cube.ply").read_bytes())
            assert r.status_code == 507, r.text
            assert "disk is full" in r.json()["detail"]
            assert c.get("/v1/jobs").json()["total"] == total
        assert tree(api.staging_dir) == []
    finally:
        filler.release()
        stop_app(api)
