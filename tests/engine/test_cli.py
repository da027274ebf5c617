"""The engine's own commands (consolidate, labels), run as a user runs them: a real
subprocess of ``python -m selfsample.cli``, the engine alone (no service, no worker).
The ``selfsample`` console command that adds serve/submit/gc: tests/service/test_cli.py."""

import subprocess
import sys

import numpy as np
import plyfile
import pytest
import trimesh
from scipy.spatial import cKDTree

from harness.shapes import cube_surface


def selfsample(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "selfsample.cli", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture
def cube_xyz(tmp_path):
    path = tmp_path / "cube.xyz"
    np.savetxt(path, cube_surface(1500, noise=0.01, seed=4))
    return path


def test_consolidate_writes_the_requested_number_of_points_with_normals(tmp_path, cube_xyz):
    out = tmp_path / "out.ply"
    r = selfsample(
        "consolidate",
        str(cube_xyz),
        "-o",
        str(out),
        "--max-iterations",
        "30",
        "--min-iterations",
        "0",
        "--points",
        "2500",
        "--seed",
        "1",
    )
    assert r.returncode == 0, r.stderr
    vertex = plyfile.PlyData.read(str(out))["vertex"]
    assert vertex.count == 2500
    assert {"x", "y", "z", "nx", "ny", "nz"} <= set(vertex.data.dtype.names)
    assert "stop reason: max_iterations" in r.stderr
    assert "points in: 1500; points out: 2500" in r.stderr


def test_consolidate_to_xyz_follows_the_output_extension(tmp_path, cube_xyz):
    out = tmp_path / "out.xyz"
    r = selfsample(
        "consolidate",
        str(cube_xyz),
        "-o",
        str(out),
        "--max-iterations",
        "10",
        "--min-iterations",
        "0",
        "--points",
        "700",
        "--mode",
        "denoise",
    )
    assert r.returncode == 0, r.stderr
    assert np.loadtxt(out).shape == (700, 6)


def test_consolidate_with_mesh_writes_a_surface_over_the_output_points(tmp_path, cube_xyz):
    out, mesh_path = tmp_path / "out.ply", tmp_path / "surface.obj"
    r = selfsample(
        "consolidate", str(cube_xyz), "-o", str(out), "--mesh", str(mesh_path),
        "--max-iterations", "10", "--min-iterations", "0", "--points", "2000",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    mesh = trimesh.load(mesh_path, force="mesh")
    points = np.column_stack([plyfile.PlyData.read(str(out))["vertex"][c] for c in "xyz"])
    # alpha wrap (the default method): watertight, close around the output's points
    assert mesh.is_watertight and len(mesh.faces) > 500
    spacing = float(cKDTree(points).query(points, k=2)[0][:, 1].mean())
    assert cKDTree(points).query(mesh.vertices)[0].max() < 3 * spacing
    assert f"and {mesh_path}" in r.stderr


@pytest.mark.parametrize(
    ("flags", "reason"),
    [
        (["--mesh", "surface.xyz"], "a mesh is written as .ply, .obj, .stl"),
        (["--mesh-method", "alpha_wrap"], "needs --mesh PATH"),
        (["--mesh", "surface.ply", "--mesh-method", "poisson"], "mesh"),
    ],
)
def test_a_mesh_request_that_cannot_be_met_fails_before_training(tmp_path, cube_xyz, flags, reason):
    flags = [str(tmp_path / f) if f.startswith("surface") else f for f in flags]
    r = selfsample("consolidate", str(cube_xyz), "-o", str(tmp_path / "o.ply"), *flags)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert reason in r.stderr
    assert not (tmp_path / "o.ply").exists()


def test_bad_input_file_exits_non_zero_with_one_line_and_no_output(tmp_path):
    bad = tmp_path / "bad.xyz"
    bad.write_text("1 2 3\n4 5\n")
    out = tmp_path / "out.ply"
    r = selfsample("consolidate", str(bad), "-o", str(out))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert r.stderr.startswith("selfsample: error:")
    assert not out.exists()


def test_invalid_job_parameter_is_named_in_the_error(tmp_path, cube_xyz):
    r = selfsample("consolidate", str(cube_xyz), "-o", str(tmp_path / "o.ply"), "--p-target", "1.5")
    assert r.returncode == 2
    assert "p_target" in r.stderr and "Traceback" not in r.stderr


def test_unknown_output_extension_fails_before_training(tmp_path, cube_xyz):
    r = selfsample("consolidate", str(cube_xyz), "-o", str(tmp_path / "o.obj"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr


def test_labels_writes_the_input_with_a_label_property(tmp_path, cube_xyz):
    out = tmp_path / "labels.ply"
    r = selfsample("labels", str(cube_xyz), "-o", str(out), "--mode", "sharp")
    assert r.returncode == 0, r.stderr
    vertex = plyfile.PlyData.read(str(out))["vertex"]
    assert vertex.count == 1500
    labels = np.asarray(vertex["label"])
    assert set(np.unique(labels)) <= {0, 1} and 0 < labels.mean() < 1
    assert "positive" in r.stderr


def test_labels_refuses_an_output_that_cannot_hold_labels(tmp_path, cube_xyz):
    r = selfsample("labels", str(cube_xyz), "-o", str(tmp_path / "labels.xyz"))
    assert r.returncode == 2
    assert ".ply" in r.stderr


@pytest.mark.parametrize("command", [[], ["consolidate"], ["labels"]])
def test_help_of_the_program_and_of_every_subcommand_prints_and_exits_zero(command):
    r = selfsample(*command, "--help", timeout=60)
    assert r.returncode == 0, r.stderr
    assert "usage: selfsample" in r.stdout


def test_version_is_printed():
    r = selfsample("--version", timeout=60)
    assert r.returncode == 0
    assert r.stdout.startswith("selfsample ")


def test_an_output_folder_that_does_not_exist_fails_before_training(tmp_path, cube_xyz):
    r = selfsample("consolidate", str(cube_xyz), "-o", str(tmp_path / "no" / "such" / "o.ply"), timeout=60)
    assert r.returncode == 2
    assert "does not exist" in r.stderr and "Traceback" not in r.stderr
    assert "stop reason" not in r.stderr


def test_max_iterations_alone_lowers_the_default_floor_of_the_stop_criterion(tmp_path, cube_xyz):
    out = tmp_path / "o.ply"
    r = selfsample("consolidate", str(cube_xyz), "-o", str(out), "--max-iterations", "5", "--points", "600")
    assert r.returncode == 0, r.stderr
    assert "iterations: 5" in r.stderr


def test_a_boolean_that_is_on_by_default_can_be_turned_off(tmp_path, cube_xyz):
    out = tmp_path / "o.ply"
    r = selfsample(
        "consolidate",
        str(cube_xyz),
        "-o",
        str(out),
        "--max-iterations",
        "5",
        "--points",
        "600",
        "--no-remove-strays",
        "--no-remove-outliers",
        "--post-filter",
        "none",
    )
    assert r.returncode == 0, r.stderr
