"""``selfsample serve`` runs the whole service; ``selfsample submit`` drives it like a station."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import laspy
import numpy as np
import plyfile
import pytest
import trimesh

from harness import REPO
from harness.ports import free_port
from harness.settings import fast_settings, subprocess_env
from harness.shapes import cube_points, write_cube
from harness.waiting import wait_until
from selfsample.io import write_scan

pytestmark = pytest.mark.slow

JOB_OPTIONS = [
    "--max-iterations",
    "12",
    "--min-iterations",
    "0",
    "--eval-interval",
    "4",
    "--subset-size",
    "128",
    "--batch-size",
    "1",
    "--points",
    "3000",
    "--device",
    "cpu",
]


def selfsample(*args: str) -> list[str]:
    """The ``selfsample`` console command (its entry, ``service.cli:main``, from this tree)."""
    return [sys.executable, "-m", "service.cli", *args]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """``selfsample serve`` with its embedded Redis (no SELFSAMPLE_REDIS_URL), one worker."""
    tmp = tmp_path_factory.mktemp("serve")
    settings = fast_settings(tmp, redis_url=None, api_keys="station-key")
    env = subprocess_env(settings)
    port = free_port()
    log = open(tmp / "serve.log", "wb")
    proc = subprocess.Popen(
        selfsample("serve", "--port", str(port), "--workers", "1"),
        env=env,
        cwd=tmp,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"

    def ready():
        try:
            return httpx.get(f"{url}/readyz", timeout=2).json()["workers"] >= 1
        except Exception:
            assert proc.poll() is None, (tmp / "serve.log").read_text()
            return False

    wait_until(ready, 90, interval=0.3, what="selfsample serve to be ready")
    yield url, proc, env, tmp
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)


def _submit(served, *args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    url, _, env, tmp = served
    return subprocess.run(
        selfsample("submit", *args, "--server", url), env=env, cwd=tmp, capture_output=True, text=True, timeout=timeout
    )


def test_submit_wait_writes_the_result_file(served, tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    out = tmp_path / "out" / "cube-dense.ply"
    out.parent.mkdir()
    done = _submit(served, str(scan), "--api-key", "station-key", *JOB_OPTIONS, "--wait", "-o", str(out))
    assert done.returncode == 0, done.stderr
    assert len(plyfile.PlyData.read(str(out))["vertex"]) == 3000
    assert "succeeded" in done.stderr
    job_id = done.stdout.strip().splitlines()[0]
    assert len(job_id) == 32


def test_submit_writes_xyz_when_the_output_says_so(served, tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    out = tmp_path / "cube.xyz"
    done = _submit(served, str(scan), "--api-key", "station-key", *JOB_OPTIONS, "-q", "-o", str(out))
    assert done.returncode == 0, done.stderr
    assert np.loadtxt(out).shape == (3000, 6)


def test_a_coloured_e57_scan_comes_back_as_laz_with_its_colours(served, tmp_path):
    points = cube_points(2000)
    red = np.where(points[:, 0] > 0, 255, 0).astype(np.uint8)
    scan = write_scan(tmp_path / "cube.e57", points, extra={"red": red, "green": red, "blue": red})
    out = tmp_path / "cube.laz"
    done = _submit(served, str(scan), "--api-key", "station-key", *JOB_OPTIONS, "-q", "-o", str(out))
    assert done.returncode == 0, done.stderr
    las = laspy.read(out)
    x, white = np.asarray(las.x), np.asarray(las.red) == 65535  # LAS colour is 16-bit
    assert len(las.points) == 3000 and white[x > 0.2].mean() > 0.95 and not white[x < -0.2].any()


def test_submit_exits_non_zero_with_the_servers_reason(served, tmp_path):
    bad = tmp_path / "bad.xyz"
    bad.write_text("1 2 3\nnot numbers here\n" * 100)
    rejected = _submit(served, str(bad), "--api-key", "station-key", "--wait")
    assert rejected.returncode == 2
    assert "HTTP 422" in rejected.stderr and "bad.xyz" in rejected.stderr
    bad_param = _submit(served, str(write_cube(tmp_path / "c.ply")), "--api-key", "station-key", "--mode", "blurry")
    assert bad_param.returncode == 2 and "mode" in bad_param.stderr
    no_key = _submit(served, str(write_cube(tmp_path / "d.ply")))
    assert no_key.returncode == 2 and "API key" in no_key.stderr


def test_submit_with_mesh_writes_the_jobs_surface_beside_the_result(served, tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    out, mesh = tmp_path / "consolidated.ply", tmp_path / "surface.stl"
    done = _submit(
        served, str(scan), "--api-key", "station-key", *JOB_OPTIONS, "-q", "-o", str(out), "--mesh", str(mesh)
    )
    assert done.returncode == 0, done.stderr
    surface = trimesh.load(mesh, force="mesh")
    assert len(surface.faces) > 100 and surface.is_watertight  # alpha wrap, the default method
    lo, hi = surface.bounds
    assert np.all(lo > -1.3) and np.all(hi < 1.3) and np.all(lo < -0.8) and np.all(hi > 0.8)  # around [-1, 1]^3


def test_submit_refuses_a_mesh_file_it_cannot_write_as_a_mesh_before_any_upload(served, tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    wrong = _submit(served, str(scan), "--api-key", "station-key", "--mesh", str(tmp_path / "cube.xyz"))
    assert wrong.returncode == 2 and ".ply, .obj, .stl" in wrong.stderr
    none = _submit(
        served, str(scan), "--api-key", "station-key", "--mesh", str(tmp_path / "m.ply"), "--mesh-method", "none"
    )
    assert none.returncode == 2 and "--mesh-method none" in none.stderr


def test_submit_retries_until_an_unreachable_server_gives_up(tmp_path):
    scan = write_cube(tmp_path / "cube.ply")
    env = {k: v for k, v in os.environ.items() if not k.startswith("SELFSAMPLE_")}
    env["PYTHONPATH"] = str(REPO)
    started = time.monotonic()
    done = subprocess.run(
        selfsample("submit", str(scan), "--server", f"http://127.0.0.1:{free_port()}", "--retries", "2"),
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 3
    assert "did not answer after 3 tries" in done.stderr
    assert time.monotonic() - started >= 0.5  # it backed off between tries


@pytest.mark.parametrize("where", ["missing folder", "under a file", "a folder"])
def test_submit_refuses_an_output_it_cannot_write_before_any_upload(tmp_path, where):
    """One line and exit 2 at once: the server here is unreachable, so any upload try would exit 3."""
    scan = write_cube(tmp_path / "cube.ply")
    (tmp_path / "a-file").write_text("not a folder")
    out = {
        "missing folder": tmp_path / "nowhere" / "out.ply",
        "under a file": tmp_path / "a-file" / "out.ply",
        "a folder": tmp_path,
    }[where]
    env = {k: v for k, v in os.environ.items() if not k.startswith("SELFSAMPLE_")}
    env["PYTHONPATH"] = str(REPO)
    done = subprocess.run(
        selfsample("submit", str(scan), "--server", f"http://127.0.0.1:{free_port()}", "-o", str(out)),
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().count("\n") == 0 and f"cannot write {out}" in done.stderr
    assert done.stdout == ""  # no job id: nothing was submitted


# The module's server is stopped by the last test below: tests that submit go above these two.
def test_serve_restarts_a_worker_that_dies(served):
    url, proc, _, _ = served
    workers = [p for p in _children(proc.pid) if b"rq.cli" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(workers) == 1
    os.kill(workers[0], signal.SIGKILL)

    def replaced():
        now = [p for p in _children(proc.pid) if b"rq.cli" in Path(f"/proc/{p}/cmdline").read_bytes()]
        return now and now[0] != workers[0] and httpx.get(f"{url}/readyz").json()["workers"] >= 1

    wait_until(replaced, 60, interval=0.3, what="serve to restart the worker")


def test_serve_shuts_everything_down_on_sigterm(served):
    url, proc, _, _ = served
    children = _children(proc.pid)
    assert children  # redis and the worker
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(40) == 0
    for pid in children:
        wait_until(lambda pid=pid: not Path(f"/proc/{pid}").exists() or _zombie(pid), 10, what=f"child {pid} to exit")
    with pytest.raises(httpx.TransportError):
        httpx.get(f"{url}/healthz", timeout=2)


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True
