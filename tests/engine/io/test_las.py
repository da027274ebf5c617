"""LAS and LAZ scans (:mod:`selfsample.io.las`), written with laspy itself."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest

from harness.scans import write_las as harness_write_las
from selfsample.io import detect_format, read_scan
from tests.engine.io.scans import N, cloud, expect_error


def write_las(path: Path, points: np.ndarray, *, compressed: bool | None = None) -> Path:
    """A LAS (LAZ when ``compressed``, else by the name) scaled to the millimetre, offset from the origin."""
    compress = path.suffix.lower() == ".laz" if compressed is None else compressed
    return harness_write_las(path, points, offset=(100.0, 200.0, 0.0), compressed=compress)


def test_las_points_are_read_scaled_to_the_millimetre(tmp_path):
    pts = cloud() + [100.0, 200.0, 0.0]
    got = read_scan(write_las(tmp_path / "scan.las", pts))
    assert len(got) == N and got.normals is None and got.scans == 1
    assert np.abs(got.points - pts).max() <= 0.0005 + 1e-9


def test_laz_is_decompressed_with_lazrs(tmp_path):
    pts = cloud()
    path = write_las(tmp_path / "scan.laz", pts)
    assert detect_format(path) == "laz"
    assert np.abs(read_scan(path).points - pts).max() <= 0.0005 + 1e-9


def test_las_is_recognised_by_its_signature_whatever_its_name(tmp_path):
    las = write_las(tmp_path / "scan.las", cloud())
    disguised = tmp_path / "export.xyz"
    disguised.write_bytes(las.read_bytes())
    assert detect_format(disguised) == "las"
    assert len(read_scan(disguised)) == N


def test_truncated_las_names_the_declared_points(tmp_path):
    data = write_las(tmp_path / "full.las", cloud()).read_bytes()
    path = tmp_path / "cut.las"
    path.write_bytes(data[: len(data) // 2])
    expect_error(path, "cut.las", "truncated", f"declares {N} points")


def test_truncated_laz_is_a_scan_error(tmp_path):
    data = write_las(tmp_path / "full.laz", cloud()).read_bytes()
    path = tmp_path / "cut.laz"
    path.write_bytes(data[: len(data) // 2])
    expect_error(path, "cut.laz", "truncated")


def test_las_named_file_without_the_signature_is_refused(tmp_path):
    path = tmp_path / "fake.las"
    path.write_bytes(b"\x01\x02" * 400)
    expect_error(path, "fake.las", "LASF")


def test_las_point_count_above_the_limit_is_refused_before_reading(tmp_path):
    path = write_las(tmp_path / "scan.las", cloud())
    expect_error(path, f"{N} points is more than the maximum of 100", max_points=100)


def test_laz_chunk_table_claiming_billions_of_chunks_is_refused_before_lazrs_allocates(tmp_path):
    path = write_las(tmp_path / "scan.laz", cloud())
    data = bytearray(path.read_bytes())
    table = int.from_bytes(data[375 + 54 + 52 : 375 + 54 + 52 + 8], "little", signed=True)  # header, laszip VLR
    data[table + 4 : table + 8] = (2_009_010_564).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    expect_error(path, "scan.laz", "chunk table is wrong", "2009010564 chunks")


@pytest.mark.parametrize("version", [(1, 4), (108, 105), (0, 4)], ids=["1.4", "108.105", "0.4"])
def test_las_declaring_extended_vlrs_past_its_end_is_refused_before_laspy_loops_over_them(tmp_path, version):
    # Found by the fuzzer: laspy reads EVLRs wherever the minor version is 4 or
    # more, whatever the major; a check that wanted 1.x skipped them, and
    # on tmpfs (where a seek far past the end succeeds) laspy then read 800
    # million empty EVLR headers, one at a time.
    data = bytearray(write_las(tmp_path / "scan.las", cloud()).read_bytes())
    data[24:26] = bytes(version)
    data[235:247] = struct.pack("<QI", 7_953_754_296_982_789_989, 808_345_888)
    shm = Path("/dev/shm")
    path = (shm if shm.is_dir() and os.access(shm, os.W_OK) else tmp_path) / f"evlrs-{os.getpid()}.las"
    path.write_bytes(bytes(data))
    try:
        expect_error(path, path.name, "808345888 extended VLRs")
    finally:
        path.unlink()


def test_colour_intensity_and_class_are_carried_and_fields_never_recorded_are_not(tmp_path):
    pts = cloud()
    ramp = np.arange(N, dtype=np.uint16)
    fields = {"red": ramp * 7, "green": ramp * 3, "blue": ramp, "intensity": ramp + 1, "classification": ramp % 3}
    got = read_scan(harness_write_las(tmp_path / "coloured.las", pts, fields=fields))
    assert sorted(got.attributes) == ["blue", "classification", "green", "intensity", "red"]
    for name, values in fields.items():
        assert got.attributes[name].tolist() == values.tolist(), name
    plain = read_scan(write_las(tmp_path / "plain.las", pts))
    assert plain.attributes == {}  # LAS stores zeros where nothing was recorded
