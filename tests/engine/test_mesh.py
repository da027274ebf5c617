"""Surfaces from a cloud (:mod:`selfsample.mesh`): CGAL's advancing front and alpha wrap."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from harness.shapes import cube_distance, cube_surface
from selfsample.mesh import mesh_format, reconstruct, write_mesh
from tests.engine.figures import check


@pytest.fixture
def cube(seed_of) -> np.ndarray:
    return cube_surface(6000, seed=seed_of(3))


def test_advancing_front_interpolates_the_points_and_keeps_the_cubes_edges(cube):
    mesh = reconstruct(cube, "advancing_front")
    # every vertex is one of the points, and every face lies on the cube
    assert cKDTree(cube).query(mesh.vertices)[0].max() < 1e-9
    # (the point spacing is about 0.06) suite 0.046; worst of seeds 0-9 0.046
    check("farthest face centre from the cube", cube_distance(mesh.triangles_center).max(), "<", 0.08)
    # closed but for a few small holes (it does not promise watertight); suite 0.0003, worst of seeds 0-9 0.001
    check("share of faces beside a hole", len(trimesh.repair.broken_faces(mesh)) / len(mesh.faces), "<", 0.005)
    # the faces on either side of an edge meet at a right angle there
    folded = np.degrees(mesh.face_adjacency_angles) > 60
    edge_midpoints = mesh.vertices[mesh.face_adjacency_edges[folded]].mean(axis=1)
    on_an_edge = (np.abs(np.abs(edge_midpoints) - 1.0) < 0.05).sum(axis=1) >= 2
    assert folded.sum() > 100
    # suite 0.966; worst of seeds 0-9 0.936
    check("share of folds on a cube edge", on_an_edge.mean(), ">", 0.85)


def test_alpha_wrap_is_watertight_even_over_a_hole_in_the_cloud(cube):
    holed = cube[np.linalg.norm(cube - [0.0, 0.0, 1.0], axis=1) > 0.4]  # a disc cut out of the top face
    mesh = reconstruct(holed, "alpha_wrap")
    assert mesh.is_watertight and mesh.is_volume
    spacing = float(cKDTree(holed).query(holed, k=2)[0][:, 1].mean())
    # the wrap lies outside the points at its offset (half a spacing); suite and worst of seeds 0-9 0.50
    check("farthest vertex from the cube, in spacings", np.abs(cube_distance(mesh.vertices)).max() / spacing, "<", 0.75)


def test_alpha_wrap_of_a_cloud_in_near_duplicate_clumps_is_one_surface(cube, seed_of):
    rng = np.random.default_rng(seed_of(4))
    clumped = np.concatenate([cube[:1500] + rng.normal(0, 1e-4, (1500, 3)) for _ in range(4)])
    mesh = reconstruct(clumped, "alpha_wrap")
    assert mesh.is_watertight and len(mesh.split(only_watertight=False)) == 1
    assert mesh.area > 20  # about the cube's 24, not a shell around each clump


def test_too_few_points_or_an_unknown_method_is_a_value_error(cube):
    with pytest.raises(ValueError, match="at least 4 points"):
        reconstruct(cube[:3], "advancing_front")
    with pytest.raises(ValueError, match="unknown mesh method"):
        reconstruct(cube, "poisson")  # type: ignore[arg-type]


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".stl"])
def test_a_mesh_is_written_in_the_format_its_name_says_and_reads_back(tmp_path, suffix):
    mesh = trimesh.creation.box()
    path = tmp_path / f"box{suffix}"
    write_mesh(path, mesh)
    back = trimesh.load(path, force="mesh")
    assert len(back.faces) == len(mesh.faces)
    assert np.allclose(np.sort(back.vertices, axis=0), np.sort(mesh.vertices, axis=0))


def test_a_mesh_name_without_a_mesh_format_is_refused():
    with pytest.raises(ValueError, match=r"\.ply, \.obj, \.stl"):
        mesh_format("out.xyz")
