"""XYZ text scans (:mod:`selfsample.io.xyz`): every separator, header and column layout
reads, bad rows are named, writes round-trip."""

from __future__ import annotations

import numpy as np
import pytest

from selfsample.io import ScanError, read_scan, write_scan
from tests.engine.io.scans import N, cloud, expect_error, unit_normals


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


def test_file_with_only_comments_and_header_has_no_points(tmp_path):
    path = tmp_path / "c.xyz"
    path.write_text("# nothing here\nx y z\n\n")
    expect_error(path, "no points")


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


def test_binary_data_named_xyz_is_not_text(tmp_path):
    path = tmp_path / "binary.xyz"
    path.write_bytes(b"1 2 3\n\x00\x9f\x01" * 200)  # no format's magic bytes (a PLY would be read as one)
    expect_error(path, "not a text file")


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


@pytest.mark.filterwarnings("error")
def test_comment_and_blank_lines_among_the_rows_raise_no_numpy_warning(tmp_path):
    """numpy notes each line without data when reading is capped at a number of rows (as it always is here)."""
    rows = [" ".join(f"{v:.6f}" for v in row) for row in cloud()]
    path = tmp_path / "commented.xyz"
    path.write_text("# scanner export\n" + "\n".join(rows[:50]) + "\n\n# pass 2\n" + "\n".join(rows[50:]) + "\n")
    assert len(read_scan(path, max_points=10_000)) == N
