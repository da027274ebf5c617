"""read_scan / write_scan (:mod:`selfsample.io.scan`, :mod:`selfsample.io.cloud`): the format a
file is read as, and the checks every scan meets whatever its format."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from selfsample.io import (
    MIN_POINTS,
    PointCloud,
    ScanError,
    detect_format,
    output_format,
    read_scan,
    scan_format,
    write_scan,
)
from tests.engine.io.scans import N, cloud, expect_error, write_ply


def test_fmt_overrides_the_extension(tmp_path):
    path = tmp_path / "scan.dat"
    np.savetxt(path, cloud())
    assert len(read_scan(path, fmt="xyz")) == N
    assert scan_format("a.PLY") == "ply" and scan_format("a.ply", "xyz") == "xyz"


def test_missing_file_is_named(tmp_path):
    expect_error(tmp_path / "nothere.xyz", "nothere.xyz", "no such file")


def test_empty_file_is_reported_empty(tmp_path):
    path = tmp_path / "empty.ply"
    path.write_bytes(b"")
    expect_error(path, "empty")


def test_unknown_extension_with_binary_content_is_rejected_with_the_known_ones(tmp_path):
    path = tmp_path / "scan.dwg"
    path.write_bytes(b"AC1032\x00\x01" * 100)
    expect_error(path, "unknown scan format", ".dwg", ".ply", ".xyz", ".las", ".e57", ".obj", ".off")


def test_unknown_extension_with_text_content_is_read_as_xyz(tmp_path):
    path = tmp_path / "scan.dat"
    np.savetxt(path, cloud())
    assert detect_format(path) == "xyz" and len(read_scan(path)) == N


def test_content_decides_over_the_name(tmp_path):
    ply = tmp_path / "scan.ply"
    write_ply(ply, cloud())
    disguised = tmp_path / "scan.xyz"
    disguised.write_bytes(ply.read_bytes())
    assert detect_format(disguised) == "ply" and len(read_scan(disguised)) == N
    assert detect_format(disguised, name="upload.bin") == "ply"


def test_unknown_fmt_is_rejected(tmp_path):
    path = tmp_path / "scan.xyz"
    np.savetxt(path, cloud())
    expect_error(path, "unknown scan format", "dwg", fmt="dwg")


def test_read_only_formats_cannot_be_written(tmp_path):
    with pytest.raises(ScanError, match="read-only"):
        write_scan(tmp_path / "out.obj", cloud())
    assert output_format("out.PLY") == "ply" and output_format("out.LAZ") == "laz"
    assert not (tmp_path / "out.obj").exists()


def test_unreadable_file_is_a_scan_error(tmp_path):
    path = tmp_path / "secret.xyz"
    np.savetxt(path, cloud())
    path.chmod(0)
    try:
        if os.access(path, os.R_OK):  # running as root: permissions do not apply
            pytest.skip("root reads every file")
        expect_error(path, "cannot read")
    finally:
        path.chmod(0o644)


def test_too_few_points_are_rejected_with_the_minimum(tmp_path):
    path = tmp_path / "few.xyz"
    np.savetxt(path, cloud(10))
    expect_error(path, "only 10 points", str(MIN_POINTS))


def test_more_than_max_points_is_rejected(tmp_path):
    path = tmp_path / "many.xyz"
    np.savetxt(path, cloud())
    expect_error(path, "maximum of 200", max_points=200)
    ply = tmp_path / "many.ply"
    write_ply(ply, cloud())
    expect_error(ply, "300 points", "maximum of 200", max_points=200)


def test_all_identical_points_have_no_extent(tmp_path):
    path = tmp_path / "same.ply"
    write_ply(path, np.ones((N, 3)))
    expect_error(path, "identical")


@pytest.mark.parametrize(
    "kwargs,phrase",
    [
        ({"normals": np.zeros((5, 3))}, "5 normals"),
        ({"normals": np.full((N, 3), np.nan)}, "NaN"),
        ({"extra": {"label": np.zeros(7)}}, "'label' has shape"),
        ({"extra": {"x": np.zeros(N)}}, "not a usable vertex property"),
        ({"extra": {"label": np.full(N, 2**40)}}, "32-bit"),
    ],
    ids=["normals_count", "normals_nan", "extra_shape", "reserved_name", "too_wide"],
)
def test_write_rejects_bad_arrays_and_leaves_nothing(tmp_path, kwargs, phrase):
    with pytest.raises(ScanError, match=phrase):
        write_scan(tmp_path / "out.ply", cloud(), **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_write_refuses_nan_points_and_leaves_nothing(tmp_path):
    points = cloud()
    points[3] = np.nan
    with pytest.raises(ScanError, match="1 rows are NaN"):
        write_scan(tmp_path / "out.xyz", points)
    assert list(tmp_path.iterdir()) == []


def test_point_cloud_length_is_its_point_count():
    assert len(PointCloud(points=np.zeros((4, 3)))) == 4


FUZZ_REGRESSIONS = sorted((Path(__file__).parent / "fuzz_regressions").iterdir())


@pytest.mark.parametrize("found", FUZZ_REGRESSIONS, ids=[p.name for p in FUZZ_REGRESSIONS])
def test_every_input_the_fuzzer_once_hung_or_crashed_on_is_a_scan_error(found, tmp_path):
    """Read in a child with a deadline (a regression is a hang or a dead process),
    on tmpfs where there is one: a seek far past the end succeeds there, and
    that is where the EVLR inputs hung."""
    shm = Path("/dev/shm")
    where = Path(tempfile.mkdtemp(dir=shm)) if shm.is_dir() and os.access(shm, os.W_OK) else tmp_path
    path = where / found.name
    path.write_bytes(found.read_bytes())
    code = f"from selfsample.io import ScanError, read_scan\ntry: read_scan({str(path)!r})\nexcept ScanError as e: print(e)"
    try:
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    finally:
        shutil.rmtree(where, ignore_errors=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(found.name), done.stdout
