"""Take the README's dashboard screenshots against a real, freshly started stack.

    python -m tests.browser.screenshots [--out docs/screenshots] [--data ../shared/data]

Starts a redis-server, one ``rq worker`` and the API (the same helpers the
tests use), submits a few real jobs (fandisk trained to the end, one that
fails, one canceled, one still training), then photographs the job list
and the finished job's page in headless Chromium. PNGs are palette-reduced
to stay small enough for a repository (< 400 KB each).
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from harness import REPO
from harness.api import serve_app, stop_app, wait_for_state
from harness.redis_server import start_redis
from harness.settings import fast_settings
from harness.workers import WorkerFactory
from tests.browser.conftest import API_KEY, CHROMIUM_ARGS, chromium_path

MAX_BYTES = 400 * 1024


def sample_mesh(obj: Path, n: int, out: Path) -> Path:
    """Points on a mesh's surface, as a station's scan of it would be."""
    import trimesh

    from selfsample.io import write_scan

    mesh = trimesh.load(obj, force="mesh")
    points, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    return write_scan(out, np.asarray(points))


def submit(client: httpx.Client, scan: Path, **params: str) -> str:
    with open(scan, "rb") as f:
        resp = client.post("/v1/jobs", files={"file": (scan.name, f)}, data=params)
    if resp.status_code != 202:
        raise SystemExit(f"submitting {scan.name} failed: HTTP {resp.status_code} {resp.text}")
    return resp.json()["id"]


def save_png(png: bytes, path: Path) -> int:
    """Write ``png`` with at most 256 colours (flat UI + point colours survive it)."""
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    for colours in (256, 128, 64):
        buf = io.BytesIO()
        img.quantize(colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(buf, "PNG", optimize=True)
        if buf.tell() < MAX_BYTES:
            break
    path.write_bytes(buf.getvalue())
    return buf.tell()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "screenshots")
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    with tempfile.TemporaryDirectory(prefix="screenshots-") as tmp_name:
        tmp = Path(tmp_name)
        redis = start_redis(tmp)
        settings = fast_settings(tmp, redis.url, max_upload_bytes=64 * 1024 * 1024, progress_interval=0.5)
        workers = WorkerFactory(settings, tmp)
        api = None
        try:
            workers.start()
            api = serve_app(settings)
            with api.client(API_KEY) as client:
                fandisk = sample_mesh(args.data / "fandisk.obj", 8000, tmp / "fandisk.ply")
                done = submit(
                    client,
                    fandisk,
                    mode="sharp",
                    points="32000",
                    max_iterations="400",
                    eval_interval="20",
                    min_iterations="100",
                    time_budget="150",
                    label="station 2 · fandisk test part",
                    device="cpu",
                )
                wait_for_state(client, done, {"succeeded", "failed"}, timeout=600)
                anchor = args.data / "anchor.xyz"
                canceled = submit(
                    client,
                    anchor,
                    mode="sparse",
                    time_budget="3000",
                    max_iterations="100000",
                    label="operator canceled",
                    device="cpu",
                )
                wait_for_state(client, canceled, {"training"}, timeout=300)
                # a job whose input vanished from storage while it waited: a real failure
                failed = submit(
                    client, fandisk, max_iterations="10", min_iterations="0", label="input lost from storage"
                )
                (Path(settings.storage_url) / "jobs" / failed / "input.ply").unlink()
                client.post(f"/v1/jobs/{canceled}/cancel")
                wait_for_state(client, canceled, {"canceled"}, timeout=300)
                wait_for_state(client, failed, {"failed", "succeeded"}, timeout=300)
                running = submit(
                    client,
                    anchor,
                    mode="sparse",
                    time_budget="3000",
                    max_iterations="5000",
                    label="station 1 · nightly scan",
                    device="cpu",
                )
                queued = submit(
                    client, fandisk, mode="denoise", time_budget="600", label="waiting for a worker", device="cpu"
                )
                wait_for_state(client, running, {"training"}, timeout=300)
                time.sleep(8)  # some iterations, so the bar has moved

                from playwright.sync_api import sync_playwright

                with sync_playwright() as pw:
                    browser = pw.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
                    ctx = browser.new_context(viewport={"width": 1280, "height": 640})
                    ctx.add_init_script(f"sessionStorage.setItem('selfsample.apiKey', {API_KEY!r});")
                    page = ctx.new_page()
                    page.goto(api.url + "/")
                    page.wait_for_selector(f"tr.job-row[data-job-id='{running}']")
                    page.wait_for_timeout(500)
                    size = save_png(page.screenshot(full_page=True), args.out / "jobs-list.png")
                    print(f"jobs-list.png: {size} bytes")
                    page.set_viewport_size({"width": 1280, "height": 900})
                    page.goto(api.url + f"/#/jobs/{done}")
                    page.wait_for_selector("#viewer-result[data-loaded='1']", timeout=60_000)
                    page.wait_for_timeout(500)
                    size = save_png(page.screenshot(full_page=True), args.out / "job-page.png")
                    print(f"job-page.png: {size} bytes")
                    browser.close()
                for job in (running, queued):
                    client.post(f"/v1/jobs/{job}/cancel")
        finally:
            if api is not None:
                stop_app(api)
            workers.stop_all()
            redis.proc.terminate()
            redis.proc.wait(10)


if __name__ == "__main__":
    main()
