"""``python -m selfsample.cli consolidate`` on the scanner formats (LAS here): read in, written in the
output's format with the scan's colour, and a broken file gives one line and a non-zero exit, never a
traceback."""

import subprocess
import sys

import laspy
import numpy as np

from harness.scans import las_bytes
from harness.shapes import cube_surface


def write_las(path, points, fields=None):
    path.write_bytes(las_bytes(points, scale=0.0001, fields=fields))
    return path


def selfsample(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "selfsample.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_truncated_las_exits_non_zero_with_one_line_and_no_output(tmp_path):
    data = write_las(tmp_path / "full.las", cube_surface(1200, seed=1)).read_bytes()
    scan = tmp_path / "cut.las"
    scan.write_bytes(data[: len(data) // 2])
    out = tmp_path / "out.ply"
    r = selfsample("consolidate", str(scan), "-o", str(out))
    assert r.returncode != 0 and not out.exists()
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "cut.las" in r.stderr and "truncated" in r.stderr


def test_consolidate_writes_the_output_as_its_extension_says_with_the_scans_colour(tmp_path):
    points = cube_surface(1200, noise=0.01, seed=4)
    red = np.where(points[:, 0] > 0, 65535, 0).astype(np.uint16)
    scan = write_las(tmp_path / "in.las", points, {"red": red, "green": red, "blue": red})
    out = tmp_path / "out.laz"
    r = selfsample(
        "consolidate", str(scan), "-o", str(out), "--max-iterations", "10", "--min-iterations", "0", "--points", "800"
    )
    assert r.returncode == 0, r.stderr
    assert "points in: 1200" in r.stderr
    las = laspy.read(out)
    assert las.header.point_format.id == 7 and len(las.points) == 800 and "nx" in las.point_format.extra_dimension_names
    x, white = np.asarray(las.x), np.asarray(las.red) == 65535
    assert white[x > 0.2].mean() > 0.95 and not white[x < -0.2].any()


def test_a_read_only_output_format_is_refused_before_training(tmp_path):
    scan = write_las(tmp_path / "in.las", cube_surface(1200, seed=1))
    r = selfsample("consolidate", str(scan), "-o", str(tmp_path / "out.off"))
    assert r.returncode != 0 and "read-only" in r.stderr and "Traceback" not in r.stderr
