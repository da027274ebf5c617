"""``python -m selfsample.cli consolidate`` on the read-only scan formats (LAS here): read in, PLY out,
and a broken file gives one line and a non-zero exit, never a traceback."""

import subprocess
import sys

import plyfile

from harness.scans import las_bytes
from harness.shapes import cube_surface


def write_las(path, points):
    path.write_bytes(las_bytes(points, scale=0.0001))
    return path


def selfsample(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "selfsample.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_consolidate_reads_a_las_scan_and_writes_ply(tmp_path):
    scan = write_las(tmp_path / "in.las", cube_surface(1200, noise=0.01, seed=4))
    out = tmp_path / "out.ply"
    r = selfsample(
        "consolidate", str(scan), "-o", str(out), "--max-iterations", "10", "--min-iterations", "0", "--points", "800"
    )
    assert r.returncode == 0, r.stderr
    assert plyfile.PlyData.read(str(out))["vertex"].count == 800
    assert "points in: 1200" in r.stderr


def test_truncated_las_exits_non_zero_with_one_line_and_no_output(tmp_path):
    data = write_las(tmp_path / "full.las", cube_surface(1200, seed=1)).read_bytes()
    scan = tmp_path / "cut.las"
    scan.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out.ply"
    r = selfsample("consolidate", str(scan), "-o", str(out))
    assert r.returncode != 0 and not out.exists()
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "cut.las" in r.stderr and "truncated" in r.stderr


def test_a_read_only_output_format_is_refused_before_training(tmp_path):
    scan = write_las(tmp_path / "in.las", cube_surface(1200, seed=1))
    r = selfsample("consolidate", str(scan), "-o", str(tmp_path / "out.las"))
    assert r.returncode != 0 and "read-only" in r.stderr and "Traceback" not in r.stderr
