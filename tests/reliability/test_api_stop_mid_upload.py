"""The API dies or stops in the middle of an upload: no half-written input is ever queued.

A raw socket sends the first megabyte of a multipart upload, waits until the
API is writing it to its staging file, and then the API process is killed
(SIGKILL) or asked to stop (SIGTERM) while the station gives up. After a
restart there is no job, nothing in the storage, nothing on the queue; the
killed process's staging file is swept once it is stale.
"""

from __future__ import annotations

import os
import signal
import socket
import time
from pathlib import Path

import pytest
from redis import Redis

from harness.api import api_process
from harness.files import tree
from harness.jobs import TINY_JOB
from harness.shapes import cube_points
from harness.waiting import wait_until
from worker import queue as jobqueue

pytestmark = pytest.mark.slow

BOUNDARY = "reliability-boundary"


def _multipart_head(size: int) -> tuple[bytes, bytes]:
    """(request head + form fields + file part header, closing boundary) for a ``size``-byte file."""
    fields = "".join(
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n' for k, v in TINY_JOB.items()
    )
    part = f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="file"; filename="big.xyz"\r\n\r\n'
    tail = f"\r\n--{BOUNDARY}--\r\n".encode()
    body_len = len(fields) + len(part) + size + len(tail)
    head = (
        f"POST /v1/jobs HTTP/1.1\r\nHost: x\r\nX-API-Key: test-key\r\n"
        f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {body_len}\r\n\r\n"
    )
    return (head + fields + part).encode(), tail


def _scan_bytes(size: int) -> bytes:
    line = b"".join(b"%.6f %.6f %.6f\n" % tuple(p) for p in cube_points(2000))
    return (line * (size // len(line) + 1))[:size]


def _start_upload(port: int, size: int) -> socket.socket:
    """Send the head and a third of the file, then nothing more."""
    head, _ = _multipart_head(size)
    sock = socket.create_connection(("127.0.0.1", port))
    sock.sendall(head + _scan_bytes(size)[: size // 3])
    return sock


def _staged(settings) -> list:
    staging = settings.work_dir / "uploads"
    return sorted(staging.glob("upload-*.part")) if staging.is_dir() else []


def _nothing_queued(api, settings) -> None:
    with api.client() as c:
        listing = c.get("/v1/jobs").json()
    assert listing["total"] == 0, listing
    assert jobqueue.queued_count(Redis.from_url(settings.redis_url), settings) == 0
    assert tree(Path(settings.storage_url) / "jobs") == []


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "sigterm"])
def test_api_stopped_mid_upload_queues_nothing(service_settings, tmp_path, sig):
    settings = service_settings
    api = api_process(settings, tmp_path)
    api.start()
    size = 3 * 1024 * 1024
    sock = _start_upload(api.port, size)
    staged = wait_until(
        lambda: [p for p in _staged(settings) if p.stat().st_size > 0], 20, what="the upload to reach the staging file"
    )
    api.proc.send_signal(sig)
    if sig == signal.SIGTERM:
        time.sleep(0.5)  # uvicorn stops accepting and waits for the request; the station gives up
    sock.close()
    api.proc.wait(30)

    api.start()  # the same port, the same disks
    try:
        _nothing_queued(api, settings)
        if sig == signal.SIGTERM:
            assert _staged(settings) == [], "a graceful stop removes the partial upload"
        else:
            assert [p.name for p in _staged(settings)] == [staged[0].name]  # fresh: another API may own it
            old = time.time() - 2 * 3600
            os.utime(staged[0], (old, old))
            api.stop()
            api.start()
            assert _staged(settings) == [], "a stale partial upload is swept at start-up"
            _nothing_queued(api, settings)
    finally:
        api.stop()


def test_client_that_vanishes_mid_upload_leaves_nothing(api, service_settings):
    """The other half: the station (not the API) dies after sending part of the file."""
    sock = _start_upload(int(api.url.rsplit(":", 1)[1]), 2 * 1024 * 1024)
    wait_until(lambda: _staged(service_settings), 20, what="the upload to start")
    sock.close()
    wait_until(lambda: not _staged(service_settings), 20, what="the partial upload to be removed")
    with api.client() as c:
        assert c.get("/v1/jobs").json()["total"] == 0
