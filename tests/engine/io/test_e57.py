"""E57 scans (:mod:`selfsample.io.e57`), written with pye57: every scan merged, each pose applied."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pye57

from selfsample.io import detect_format, read_scan
from tests.engine.io.scans import cloud, expect_error

QUARTER_TURN_Z = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # w x y z: 90 degrees about z


def write_e57(
    path: Path,
    scans: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    fields: list[dict[str, np.ndarray]] | None = None,
) -> Path:
    """(points, rotation quaternion w x y z, translation) per scan, and per scan its other
    E57 fields (``colorRed``, ``intensity``, ...)."""
    e57 = pye57.E57(str(path), mode="w")
    for index, (points, rotation, translation) in enumerate(scans):
        columns = {f"cartesian{c}": np.ascontiguousarray(points[:, i]) for i, c in enumerate("XYZ")}
        columns.update((fields or [{}] * len(scans))[index])
        e57.write_scan_raw(columns, rotation=rotation, translation=translation)
    e57.close()
    return path


def two_scans(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    a, b = cloud(200, seed=1), cloud(150, seed=2)
    path = write_e57(
        tmp_path / "site.e57",
        [(a, np.array([1.0, 0.0, 0.0, 0.0]), np.array([10.0, 0.0, 0.0])), (b, QUARTER_TURN_Z, np.array([0, 0, 5.0]))],
    )
    return path, a, b


def test_every_scan_is_merged_in_the_files_frame_with_its_pose_applied(tmp_path):
    path, a, b = two_scans(tmp_path)
    got = read_scan(path)
    assert got.scans == 2 and len(got) == len(a) + len(b)
    assert np.allclose(got.points[: len(a)], a + [10.0, 0.0, 0.0], atol=1e-6)
    turned = np.column_stack([-b[:, 1], b[:, 0], b[:, 2] + 5.0])  # R_z(90) b + (0, 0, 5)
    assert np.allclose(got.points[len(a) :], turned, atol=1e-6)


def test_a_single_scan_file_says_one_scan(tmp_path):
    pts = cloud()
    path = write_e57(tmp_path / "one.e57", [(pts, np.array([1.0, 0, 0, 0]), np.zeros(3))])
    got = read_scan(path)
    assert got.scans == 1 and np.allclose(got.points, pts, atol=1e-9)


def test_e57_is_recognised_by_its_signature_whatever_its_name(tmp_path):
    path, a, b = two_scans(tmp_path)
    disguised = tmp_path / "scan.ply"
    disguised.write_bytes(path.read_bytes())
    assert detect_format(disguised) == "e57"
    assert len(read_scan(disguised)) == len(a) + len(b)


def test_truncated_e57_is_a_scan_error_without_the_librarys_debug_dump(tmp_path):
    path, _, _ = two_scans(tmp_path)
    data = path.read_bytes()
    cut = tmp_path / "cut.e57"
    cut.write_bytes(data[: len(data) // 2])
    message = expect_error(cut, "cut.e57", "not a readable E57 file")
    assert "****" not in message and str(tmp_path) not in message


def test_e57_named_file_without_the_signature_is_refused(tmp_path):
    path = tmp_path / "fake.e57"
    path.write_bytes(b"\x00\x01" * 600)
    expect_error(path, "fake.e57", "ASTM-E57")


def test_e57_points_above_the_limit_are_refused_before_reading(tmp_path):
    path, _, _ = two_scans(tmp_path)
    expect_error(path, "350 points in 2 scans is more than the maximum of 300", max_points=300)


def test_colour_and_intensity_of_every_scan_are_carried_as_attributes(tmp_path):
    a, b = cloud(200, seed=1), cloud(150, seed=2)
    shades = [np.full(len(a), 200, np.uint8), np.full(len(b), 30, np.uint8)]
    fields = [
        {"colorRed": s, "colorGreen": s // 2, "colorBlue": s // 4, "intensity": s.astype(np.float32) / 255}
        for s in shades
    ]
    identity = np.array([1.0, 0, 0, 0])
    path = write_e57(tmp_path / "coloured.e57", [(a, identity, np.zeros(3)), (b, identity, np.zeros(3))], fields)
    got = read_scan(path)
    assert sorted(got.attributes) == ["blue", "green", "intensity", "red"]
    assert got.attributes["red"].tolist() == [200] * len(a) + [30] * len(b)
    assert np.allclose(got.attributes["intensity"][: len(a)], 200 / 255, atol=1e-3)
