"""Writing every output format (PLY, XYZ, LAS, LAZ, E57): what each holds comes back from the readers."""

from __future__ import annotations

import laspy
import numpy as np
import pytest

from selfsample.io import OUTPUT_FORMATS, ScanError, attributes_for, read_scan, write_scan

N = 400


def survey_cloud() -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Points on survey coordinates (far from the origin), unit normals and one attribute of each kind."""
    rng = np.random.default_rng(7)
    points = rng.normal(size=(N, 3)) * 12.0 + [651_000.0, 5_412_000.0, 310.0]
    normals = rng.normal(size=(N, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    attributes = {
        "red": rng.integers(0, 256, N).astype(np.uint8),
        "green": rng.integers(0, 256, N).astype(np.uint8),
        "blue": rng.integers(0, 256, N).astype(np.uint8),
        "intensity": rng.integers(0, 4096, N).astype(np.uint16),
        "classification": rng.integers(1, 7, N).astype(np.uint8),
        "curvature": rng.random(N).astype(np.float32),
    }
    return points, normals, attributes


@pytest.mark.parametrize("fmt", OUTPUT_FORMATS)
def test_every_output_format_reads_back_its_points_normals_and_the_attributes_it_holds(tmp_path, fmt):
    points, normals, attributes = survey_cloud()
    path = write_scan(tmp_path / f"out.{fmt}", points, normals, extra=attributes_for(fmt, attributes))
    back = read_scan(path)
    extent = float(np.ptp(points, axis=0).max())
    # PLY doubles are exact; LAS integers on a decimal scale keep ~9 digits of the extent,
    # E57 single floats about the centre ~7; XYZ text keeps 12 digits of the coordinate.
    tolerance = {"ply": 0.0, "las": 1e-8, "laz": 1e-8, "e57": 1e-7}.get(fmt, 0.0) * extent
    if fmt == "xyz":
        tolerance = 1e-12 * float(np.abs(points).max())
    assert len(back) == N and np.abs(back.points - points).max() <= tolerance
    if fmt == "e57":
        assert back.normals is None  # E57 has no standard normal field
    else:
        assert back.normals is not None and np.abs(back.normals - normals).max() < 1e-6
    expected = {"ply": set(attributes), "las": set(attributes), "laz": set(attributes), "xyz": set()}
    expected["e57"] = {"red", "green", "blue", "intensity"}
    assert set(back.attributes) == expected[fmt]
    for name, values in back.attributes.items():
        want = attributes[name].astype(np.float64)
        if fmt in ("las", "laz") and name in ("red", "green", "blue"):
            want = want * 257  # LAS colour is 16-bit: 8-bit white stays white
        assert np.array_equal(values.astype(np.float64), want), name


def test_las_colour_is_16_bit_and_e57_colour_8_bit_whatever_the_source(tmp_path):
    points, _, _ = survey_cloud()
    deep = {c: np.full(N, 65535, np.uint16) for c in ("red", "green", "blue")}
    las = laspy.read(write_scan(tmp_path / "white.las", points, extra=deep))
    assert las.header.point_format.id == 7 and int(las.red.min()) == 65535
    e57 = read_scan(write_scan(tmp_path / "white.e57", points, extra=deep))
    assert e57.attributes["red"].dtype == np.uint8 and int(e57.attributes["red"].min()) == 255


def test_las_without_colour_uses_the_colourless_point_format(tmp_path):
    points, _, _ = survey_cloud()
    las = laspy.read(write_scan(tmp_path / "plain.las", points))
    assert las.header.point_format.id == 6 and las.header.version.minor == 4


def test_xyz_refuses_attributes_rather_than_dropping_them(tmp_path):
    points, _, attributes = survey_cloud()
    with pytest.raises(ScanError, match="XYZ text holds no extra properties"):
        write_scan(tmp_path / "out.xyz", points, extra=attributes)
    assert attributes_for("xyz", attributes) == {} and not (tmp_path / "out.xyz").exists()


@pytest.mark.parametrize("fmt", ["ply", "las", "e57"])
def test_an_attribute_that_is_not_one_value_a_point_is_refused_before_writing(tmp_path, fmt):
    points, _, _ = survey_cloud()
    with pytest.raises(ScanError, match=r"'intensity' has shape \(401,\), expected \(400,\)"):
        write_scan(tmp_path / f"out.{fmt}", points, extra={"intensity": np.zeros(N + 1, np.float32)})
    assert list(tmp_path.iterdir()) == []


def test_a_las_field_name_las_cannot_hold_is_refused_and_nothing_is_left(tmp_path):
    points, _, _ = survey_cloud()
    with pytest.raises(ScanError, match="not a usable LAS field name"):
        write_scan(tmp_path / "out.las", points, extra={"no good": np.zeros(N, np.float32)})
    assert list(tmp_path.iterdir()) == []


def test_an_e57_write_that_fails_half_way_leaves_no_temporary(tmp_path, monkeypatch):
    """libE57Format writes to a path of its own: a failure inside it (a fake here: a real one
    needs a full disk) must still leave the folder as it was."""
    import pye57

    def fail(self, data, **kwargs):
        raise RuntimeError("E57 element failed")

    monkeypatch.setattr(pye57.E57, "write_scan_raw", fail)
    points, _, _ = survey_cloud()
    with pytest.raises(ScanError, match="cannot write .*out.e57"):
        write_scan(tmp_path / "out.e57", points)
    assert list(tmp_path.iterdir()) == []


def test_obj_and_off_stay_read_only(tmp_path):
    points, _, _ = survey_cloud()
    for name in ("out.obj", "out.off"):
        with pytest.raises(ScanError, match="read-only here; write one of .ply, .xyz, .las, .laz, .e57"):
            write_scan(tmp_path / name, points)
    assert list(tmp_path.iterdir()) == []
