"""OBJ and OFF meshes read as vertex clouds (:mod:`selfsample.io.meshfile`): vertices only, faces ignored."""

from __future__ import annotations

import numpy as np

from selfsample.io import detect_format, read_scan
from tests.engine.io.scans import N, cloud, expect_error


def obj_text(points: np.ndarray) -> str:
    rows = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in points.tolist())
    return "# exported\nmtllib cube.mtl\no cube\n" + rows + "vn 0 0 1\nvt 0.5 0.5\nf 1//1 2//1 3//1\nf 2 3 4\n"


def off_text(points: np.ndarray, keyword: str = "OFF") -> str:
    rows = "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in points.tolist())
    return f"{keyword}\n# a comment\n{len(points)} 2 0\n" + rows + "3 0 1 2\n3 1 2 3\n"


def test_obj_vertices_are_read_and_faces_normals_textures_ignored(tmp_path):
    pts = cloud()
    path = tmp_path / "mesh.obj"
    path.write_text(obj_text(pts))
    got = read_scan(path)
    assert np.array_equal(got.points, pts) and got.normals is None


def test_obj_vertex_colours_and_w_are_ignored(tmp_path):
    pts = cloud()
    path = tmp_path / "coloured.obj"
    path.write_text("".join(f"v {x} {y} {z} 0.5 0.2 0.1\n" for x, y, z in pts))
    assert np.allclose(read_scan(path).points, pts)


def test_obj_is_recognised_by_its_v_lines_whatever_its_name(tmp_path):
    path = tmp_path / "mesh.dat"
    path.write_text(obj_text(cloud()))
    assert detect_format(path) == "obj"
    assert len(read_scan(path)) == N


def test_obj_without_vertices_is_refused(tmp_path):
    path = tmp_path / "empty.obj"
    path.write_text("# nothing\no empty\n")
    expect_error(path, "empty.obj", "no vertex")


def test_obj_vertex_that_is_not_numeric_names_the_line(tmp_path):
    path = tmp_path / "bad.obj"
    path.write_text(obj_text(cloud()) + "v 1 two 3\n")
    expect_error(path, "bad.obj", "is not numeric", "'two'")


def test_off_vertices_are_read_and_faces_ignored(tmp_path):
    pts = cloud()
    path = tmp_path / "mesh.off"
    path.write_text(off_text(pts))
    assert np.array_equal(read_scan(path).points, pts)


def test_coff_with_counts_on_the_header_line_is_read(tmp_path):
    pts = cloud()
    path = tmp_path / "coloured.off"
    rows = "".join(f"{x} {y} {z} 255 0 0 255\n" for x, y, z in pts)
    path.write_text(f"COFF {len(pts)} 0 0\n" + rows)
    assert np.allclose(read_scan(path).points, pts)


def test_off_is_recognised_by_its_header_whatever_its_name(tmp_path):
    path = tmp_path / "mesh.txt"
    path.write_text(off_text(cloud()))
    assert detect_format(path) == "off"
    assert len(read_scan(path)) == N


def test_truncated_off_says_how_many_vertices_it_found(tmp_path):
    path = tmp_path / "cut.off"
    lines = off_text(cloud()).splitlines(keepends=True)
    path.write_text("".join(lines[:103]))  # header, comment, counts and 100 vertices
    expect_error(path, "cut.off", "truncated", f"declares {N} vertices, found 100")


def test_off_with_a_huge_vertex_count_is_refused_without_reading(tmp_path):
    path = tmp_path / "huge.off"
    path.write_text("OFF\n1000000000000 0 0\n0 0 0\n")
    expect_error(path, "huge.off", "truncated or its header is wrong")


def test_binary_off_is_refused_by_name(tmp_path):
    path = tmp_path / "mesh.off"
    path.write_bytes(b"OFF BINARY\n" + b"\x00\x01" * 200)
    expect_error(path, "binary OFF is not supported")
