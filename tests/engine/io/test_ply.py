"""PLY scans (:mod:`selfsample.io.ply`): every encoding and property layout reads,
bad headers and data get a clear ScanError, writes round-trip."""

from __future__ import annotations

import numpy as np
import plyfile
import pytest

from selfsample.io import read_scan, write_scan
from tests.engine.io.scans import N, cloud, expect_error, unit_normals, write_ply


@pytest.mark.parametrize(
    "text,byte_order", [(True, "="), (False, "<"), (False, ">")], ids=["ascii", "binary_le", "binary_be"]
)
@pytest.mark.parametrize("coord", ["f4", "f8"], ids=["float", "double"])
def test_read_ply_every_encoding_and_coordinate_type_gives_the_written_points(tmp_path, text, byte_order, coord):
    points = cloud()
    path = tmp_path / "scan.ply"
    write_ply(path, points, coord=coord, text=text, byte_order=byte_order)
    result = read_scan(path)
    expected = points.astype(coord).astype(np.float64)
    assert result.points.dtype == np.float64 and result.points.shape == (N, 3)
    np.testing.assert_allclose(result.points, expected, rtol=1e-6 if text else 0)
    assert result.normals is None


@pytest.mark.parametrize(
    "text,byte_order", [(True, "="), (False, "<"), (False, ">")], ids=["ascii", "binary_le", "binary_be"]
)
def test_read_ply_keeps_normals_colours_and_intensity_and_ignores_faces(tmp_path, text, byte_order):
    points, normals = cloud(), unit_normals()
    path = tmp_path / "scan.ply"
    write_ply(path, points, text=text, byte_order=byte_order, normals=normals, colours=True, intensity=True, faces=True)
    result = read_scan(path)
    np.testing.assert_allclose(result.points, points.astype("f4"), rtol=1e-6)
    assert result.normals is not None
    np.testing.assert_allclose(result.normals, normals.astype("f4"), rtol=1e-6)
    assert sorted(result.attributes) == ["blue", "green", "intensity", "red"]
    assert result.attributes["red"].dtype == np.uint8 and (result.attributes["red"] == 200).all()
    assert np.allclose(result.attributes["intensity"], 0.5)


def test_attributes_written_to_ply_read_back_unchanged(tmp_path):
    points = cloud()
    extra = {"red": np.arange(len(points)) % 256, "intensity": np.linspace(0, 1, len(points)).astype(np.float32)}
    result = read_scan(write_scan(tmp_path / "out.ply", points, extra=extra))
    assert result.attributes["red"].tolist() == extra["red"].tolist()
    assert result.attributes["intensity"].tolist() == extra["intensity"].tolist()


def test_read_ply_with_faces_takes_only_the_vertices(tmp_path):
    path = tmp_path / "mesh.ply"
    write_ply(path, cloud(), faces=True, colours=True)
    assert len(read_scan(path)) == N


def test_read_ply_accepts_normal_x_style_names(tmp_path):
    vertex = np.zeros(N, dtype=[(c, "f4") for c in ("x", "y", "z", "normal_x", "normal_y", "normal_z")])
    points, normals = cloud(), unit_normals()
    for i, c in enumerate("xyz"):
        vertex[c] = points[:, i]
        vertex[f"normal_{c}"] = normals[:, i]
    path = tmp_path / "n.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(path))
    np.testing.assert_allclose(read_scan(path).normals, normals.astype("f4"))


def test_infinite_coordinates_in_ply_name_the_vertex(tmp_path):
    points = cloud()
    points[5, 2] = np.inf
    path = tmp_path / "inf.ply"
    write_ply(path, points)
    expect_error(path, "NaN or infinite", "vertex 5")


def test_truncated_binary_ply_is_a_scan_error_not_a_crash(tmp_path):
    path = tmp_path / "cut.ply"
    write_ply(path, cloud(), normals=unit_normals())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    expect_error(path, "truncated")


def test_truncated_ply_header_is_a_scan_error(tmp_path):
    path = tmp_path / "head.ply"
    write_ply(path, cloud())
    path.write_bytes(path.read_bytes()[:30])
    expect_error(path, "not a readable PLY")


def test_garbage_ply_is_a_scan_error(tmp_path):
    path = tmp_path / "garbage.ply"
    path.write_bytes(b"this is not a ply\n1 2 3\n")
    expect_error(path, "not a readable PLY")


def test_ply_without_vertices_is_rejected(tmp_path):
    element = plyfile.PlyElement.describe(np.zeros(5, dtype=[("a", "f4")]), "thing")
    path = tmp_path / "novertex.ply"
    plyfile.PlyData([element]).write(str(path))
    expect_error(path, "no vertex element")


def test_ply_vertex_without_z_is_rejected(tmp_path):
    element = plyfile.PlyElement.describe(np.zeros(N, dtype=[("x", "f4"), ("y", "f4")]), "vertex")
    path = tmp_path / "flat.ply"
    plyfile.PlyData([element]).write(str(path))
    expect_error(path, "no x, y and z")


def test_write_ply_is_binary_little_endian_by_default_and_round_trips(tmp_path):
    points, normals = cloud(), unit_normals()
    path = write_scan(tmp_path / "out.ply", points, normals)
    assert b"format binary_little_endian" in path.read_bytes()[:100]
    result = read_scan(path)
    np.testing.assert_array_equal(result.points, points)  # doubles: exact
    np.testing.assert_allclose(result.normals, normals, rtol=1e-6)


def test_write_ply_ascii_on_request_round_trips(tmp_path):
    points = cloud()
    path = write_scan(tmp_path / "out.ply", points, ascii=True)
    assert path.read_text().startswith("ply\nformat ascii")
    np.testing.assert_allclose(read_scan(path).points, points, rtol=1e-12)


def test_write_ply_extra_properties_keep_their_values_and_types(tmp_path):
    points = cloud()
    labels = np.arange(N) % 2 == 0
    score = np.linspace(0.0, 1.0, N)
    path = write_scan(
        tmp_path / "labels.ply",
        points,
        extra={"label": labels, "score": score, "cluster": np.arange(N, dtype=np.int64)},
    )
    vertex = plyfile.PlyData.read(str(path))["vertex"]
    assert vertex["label"].dtype == np.uint8
    np.testing.assert_array_equal(vertex["label"], labels.astype(np.uint8))
    np.testing.assert_allclose(vertex["score"], score)
    assert vertex["cluster"].dtype == np.uint16
    np.testing.assert_array_equal(vertex["cluster"], np.arange(N))


@pytest.mark.filterwarnings("error")
def test_a_signalling_nan_coordinate_is_refused_by_vertex_without_a_numpy_warning(tmp_path):
    """Random or corrupt bytes can spell a signalling NaN, whose cast to double makes numpy warn."""
    points = cloud().astype("f4")
    points.view(np.uint32)[5, 1] = 0x7FA00000  # a float32 signalling NaN
    path = tmp_path / "snan.ply"
    write_ply(path, points)
    expect_error(path, "NaN or infinite", "vertex 5")
