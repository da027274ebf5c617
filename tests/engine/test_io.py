"""Reading and writing scans: every PLY/XYZ flavour round-trips, every bad file gets a clear ScanError."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import plyfile
import pytest

from selfsample.io import MIN_POINTS, PointCloud, ScanError, read_scan, scan_format, write_scan

N = 300


def cloud(n: int = N, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-5.0, 5.0, (n, 3))


def unit_normals(n: int = N, seed: int = 1) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def write_ply(
    path: Path,
    points: np.ndarray,
    *,
    coord: str = "f4",
    text: bool = False,
    byte_order: str = "<",
    normals: np.ndarray | None = None,
    colours: bool = False,
    intensity: bool = False,
    faces: bool = False,
) -> None:
    """A PLY as other tools write it, made with plyfile directly (not with write_scan)."""
    fields = [("x", coord), ("y", coord), ("z", coord)]
    if normals is not None:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if colours:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if intensity:
        fields += [("intensity", "f4")]
    vertex = np.zeros(len(points), dtype=fields)
    for i, c in enumerate("xyz"):
        vertex[c] = points[:, i]
    if normals is not None:
        for i, c in enumerate(("nx", "ny", "nz")):
            vertex[c] = normals[:, i]
    if colours:
        vertex["red"] = 200
    if intensity:
        vertex["intensity"] = 0.5
    elements = [plyfile.PlyElement.describe(vertex, "vertex")]
    if faces:
        face = np.empty(len(points) - 2, dtype=[("vertex_indices", "i4", (3,))])
        face["vertex_indices"] = np.stack([np.arange(len(points) - 2) + d for d in range(3)], axis=1)
        elements.append(plyfile.PlyElement.describe(face, "face"))
    plyfile.PlyData(elements, text=text, byte_order=byte_order).write(str(path))


def expect_error(path: Path, *phrases: str, **kwargs) -> str:
    with pytest.raises(ScanError) as info:
        read_scan(path, **kwargs)
    message = str(info.value)
    for phrase in phrases:
        assert phrase in message, f"{phrase!r} not in {message!r}"
    return message


# ----------------------------------------------------------------------------- PLY flavours


@pytest.mark.parametrize("text,byte_order", [(True, "="), (False, "<"), (False, ">")],
                         ids=["ascii", "binary_le", "binary_be"])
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


@pytest.mark.parametrize("text,byte_order", [(True, "="), (False, "<"), (False, ">")],
                         ids=["ascii", "binary_le", "binary_be"])
def test_read_ply_keeps_normals_and_ignores_colours_intensity_and_faces(tmp_path, text, byte_order):
    points, normals = cloud(), unit_normals()
    path = tmp_path / "scan.ply"
    write_ply(path, points, text=text, byte_order=byte_order, normals=normals,
              colours=True, intensity=True, faces=True)
    result = read_scan(path)
    np.testing.assert_allclose(result.points, points.astype("f4"), rtol=1e-6)
    assert result.normals is not None
    np.testing.assert_allclose(result.normals, normals.astype("f4"), rtol=1e-6)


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


# ----------------------------------------------------------------------------- XYZ flavours


@pytest.mark.parametrize("sep", [" ", "\t", ",", ", "], ids=["space", "tab", "comma", "comma_space"])
@pytest.mark.parametrize("suffix", [".xyz", ".txt", ".pts", ".csv"])
def test_read_xyz_three_columns_with_any_separator_and_suffix(tmp_path, sep, suffix):
    points = cloud()
    path = tmp_path / f"scan{suffix}"
    path.write_text("\n".join(sep.join(f"{v:.9f}" for v in row) for row in points) + "\n")
    result = read_scan(path)
    np.testing.assert_allclose(result.points, points, atol=1e-9)
    assert result.normals is None


@pytest.mark.parametrize("sep", [" ", "\t", ","], ids=["space", "tab", "comma"])
def test_read_xyz_six_columns_of_unit_vectors_are_normals(tmp_path, sep):
    points, normals = cloud(), unit_normals()
    table = np.hstack([points, normals])
    path = tmp_path / "scan.xyz"
    path.write_text("\n".join(sep.join(f"{v:.9f}" for v in row) for row in table) + "\n")
    result = read_scan(path)
    np.testing.assert_allclose(result.points, points, atol=1e-9)
    np.testing.assert_allclose(result.normals, normals, atol=1e-9)


def test_read_xyz_six_columns_of_colours_are_not_normals(tmp_path):
    table = np.hstack([cloud(), np.random.default_rng(2).integers(0, 256, (N, 3))])
    path = tmp_path / "rgb.xyz"
    np.savetxt(path, table)
    result = read_scan(path)
    assert result.normals is None
    np.testing.assert_allclose(result.points, table[:, :3])


def test_read_xyz_ignores_extra_columns_such_as_intensity(tmp_path):
    table = np.hstack([cloud(), np.full((N, 1), 0.3)])
    path = tmp_path / "i.txt"
    np.savetxt(path, table)
    result = read_scan(path)
    assert result.points.shape == (N, 3) and result.normals is None


def test_read_xyz_skips_comments_blank_lines_and_a_header(tmp_path):
    points = cloud()
    rows = [" ".join(f"{v:.6f}" for v in row) for row in points]
    body = "\n".join(rows[:10]) + "\n# a comment in the middle\n\n" + "\n".join(rows[10:])
    path = tmp_path / "scan.xyz"
    path.write_text(f"// exported by a scanner\n# units: mm\nX Y Z\n{body}\n")
    np.testing.assert_allclose(read_scan(path).points, points, atol=1e-6)


def test_read_csv_with_a_header_row(tmp_path):
    points = cloud()
    path = tmp_path / "scan.csv"
    path.write_text("x,y,z\n" + "\n".join(",".join(f"{v:.6f}" for v in r) for r in points) + "\n")
    np.testing.assert_allclose(read_scan(path).points, points, atol=1e-6)


def test_fmt_overrides_the_extension(tmp_path):
    path = tmp_path / "scan.dat"
    np.savetxt(path, cloud())
    assert len(read_scan(path, fmt="xyz")) == N
    assert scan_format("a.PLY") == "ply" and scan_format("a.ply", "xyz") == "xyz"


# ----------------------------------------------------------------------------- errors


def test_missing_file_is_named(tmp_path):
    expect_error(tmp_path / "nothere.xyz", "nothere.xyz", "no such file")


def test_empty_file_is_reported_empty(tmp_path):
    path = tmp_path / "empty.ply"
    path.write_bytes(b"")
    expect_error(path, "empty")


def test_file_with_only_comments_and_header_has_no_points(tmp_path):
    path = tmp_path / "c.xyz"
    path.write_text("# nothing here\nx y z\n\n")
    expect_error(path, "no points")


def test_unknown_extension_is_rejected_with_the_known_ones(tmp_path):
    path = tmp_path / "scan.obj"
    path.write_text("v 0 0 0\n")
    expect_error(path, "unknown scan format", ".obj", ".ply", ".xyz")


def test_unknown_fmt_is_rejected(tmp_path):
    path = tmp_path / "scan.xyz"
    np.savetxt(path, cloud())
    expect_error(path, "unknown scan format", "las", fmt="las")


def test_ragged_rows_name_the_line(tmp_path):
    lines = [" ".join(map(str, row)) for row in cloud()]
    lines[41] = "1.0 2.0 3.0 4.0"
    path = tmp_path / "ragged.xyz"
    path.write_text("# header comment\n" + "\n".join(lines) + "\n")
    expect_error(path, "line 43", "ragged")


def test_non_numeric_row_names_the_line_and_the_value(tmp_path):
    lines = [" ".join(map(str, row)) for row in cloud()]
    lines[99] = "1.0 abc 3.0"
    path = tmp_path / "text.xyz"
    path.write_text("\n".join(lines) + "\n")
    expect_error(path, "line 100", "not numeric", "abc")


def test_second_header_like_line_is_non_numeric(tmp_path):
    path = tmp_path / "two_headers.xyz"
    path.write_text("x y z\nfoo bar baz\n" + "\n".join("1 2 3" for _ in range(200)))
    expect_error(path, "line 2", "not numeric")


def test_two_columns_are_not_enough(tmp_path):
    path = tmp_path / "flat.xyz"
    np.savetxt(path, cloud()[:, :2])
    expect_error(path, "at least 3 numbers", "found 2")


def test_nan_coordinates_in_xyz_name_the_line(tmp_path):
    lines = [" ".join(map(str, row)) for row in cloud()]
    lines[7] = "nan 1 2"
    path = tmp_path / "nan.xyz"
    path.write_text("\n".join(lines) + "\n")
    expect_error(path, "NaN or infinite", "line 8")


def test_infinite_coordinates_in_ply_name_the_vertex(tmp_path):
    points = cloud()
    points[5, 2] = np.inf
    path = tmp_path / "inf.ply"
    write_ply(path, points)
    expect_error(path, "NaN or infinite", "vertex 5")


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


def test_binary_data_named_xyz_is_not_text(tmp_path):
    path = tmp_path / "binary.xyz"
    write_ply(path, cloud())  # a binary PLY with the wrong extension
    expect_error(path, "not a text file")


# ----------------------------------------------------------------------------- writing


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
    path = write_scan(tmp_path / "labels.ply", points, extra={"label": labels, "score": score,
                                                             "cluster": np.arange(N, dtype=np.int64)})
    vertex = plyfile.PlyData.read(str(path))["vertex"]
    assert vertex["label"].dtype == np.uint8
    np.testing.assert_array_equal(vertex["label"], labels.astype(np.uint8))
    np.testing.assert_allclose(vertex["score"], score)
    assert vertex["cluster"].dtype == np.uint16
    np.testing.assert_array_equal(vertex["cluster"], np.arange(N))


def test_write_xyz_with_normals_has_six_columns_and_round_trips(tmp_path):
    points, normals = cloud(), unit_normals()
    path = write_scan(tmp_path / "out.xyz", points, normals)
    assert len(path.read_text().splitlines()[0].split()) == 6
    result = read_scan(path)
    np.testing.assert_allclose(result.points, points, rtol=1e-11)
    np.testing.assert_allclose(result.normals, normals, rtol=1e-11)


def test_write_xyz_refuses_extra_properties(tmp_path):
    with pytest.raises(ScanError, match="extra properties"):
        write_scan(tmp_path / "out.xyz", cloud(), extra={"label": np.zeros(N, bool)})
    assert list(tmp_path.iterdir()) == []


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


def test_written_file_is_readable_by_others_like_a_plain_open(tmp_path):
    path = write_scan(tmp_path / "out.ply", cloud())
    assert path.stat().st_mode & 0o777 == 0o644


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


def test_write_into_a_missing_folder_is_a_scan_error(tmp_path):
    with pytest.raises(ScanError, match="does not exist"):
        write_scan(tmp_path / "nope" / "out.ply", cloud())


def test_write_over_a_directory_fails_and_removes_its_temp_file(tmp_path):
    (tmp_path / "out.ply").mkdir()
    with pytest.raises(ScanError, match="cannot write"):
        write_scan(tmp_path / "out.ply", cloud())
    assert [p.name for p in tmp_path.iterdir()] == ["out.ply"]
    assert (tmp_path / "out.ply").is_dir()


@pytest.mark.parametrize("name", ["out.ply", "out.xyz"])
def test_write_that_fails_midway_keeps_the_old_file_and_leaves_no_temp(tmp_path, name):
    """A file-size limit makes the OS refuse the write half way, as a full disk would."""
    target = tmp_path / name
    target.write_text("old contents\n")
    script = textwrap.dedent(
        f"""
        import resource, signal, sys
        import numpy as np
        from selfsample.io import ScanError, write_scan
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20000, resource.RLIM_INFINITY))
        try:
            write_scan({str(target)!r}, np.random.default_rng(0).normal(size=(50000, 3)))
        except ScanError as exc:
            print("ScanError:", exc)
            sys.exit(3)
        """
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert run.returncode == 3, run.stderr
    assert "cannot write" in run.stdout
    assert [p.name for p in tmp_path.iterdir()] == [name]
    assert target.read_text() == "old contents\n"


def test_point_cloud_length_is_its_point_count():
    assert len(PointCloud(points=np.zeros((4, 3)))) == 4
