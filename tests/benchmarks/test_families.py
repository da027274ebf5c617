"""The shape families (issue 20): closed unit-diagonal meshes, the right creases, and
the measures made for them, on inputs whose answer is known in advance."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

pytest.importorskip("manifold3d", reason="manifold3d (the test and bench extras) builds the family shapes")

from benchmarks.quality import cases  # noqa: E402
from benchmarks.quality import families as fam  # noqa: E402
from benchmarks.quality import metrics as m  # noqa: E402
from benchmarks.quality.evaluate import (  # noqa: E402
    EDGE_ANGLE_DEG,
    EDGE_LIKE_K,
    EDGE_LIKE_THRESHOLD,
    build_truth,
    evaluate,
)
from benchmarks.quality.family_bench import main, method_names, shape_names  # noqa: E402
from benchmarks.quality.family_report import family_ratio, summary  # noqa: E402
from harness import REPO  # noqa: E402

SYNTHETIC = fam.family_shapes(include_real=False)
ALL_SHAPES = [s for shapes in SYNTHETIC.values() for s in shapes]


def edge_like_share(points: np.ndarray) -> float:
    return float(np.mean(m.surface_variation(points, EDGE_LIKE_K) > EDGE_LIKE_THRESHOLD))


def perfect_sample(shape: str, n: int = 3000) -> np.ndarray:
    return cases.sample_uniform(fam.build_shape(shape), n, seed=1)[0]


# ------------------------------------------------------------------ meshes
@pytest.mark.parametrize("shape", ALL_SHAPES)
def test_every_shape_is_a_closed_mesh_with_a_unit_diagonal(shape):
    mesh = fam.build_shape(shape)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert np.linalg.norm(mesh.extents) == pytest.approx(1.0)
    assert np.allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-9)


def test_there_are_at_least_twelve_shapes_in_six_families():
    assert len(fam.family_shapes()) == 6 and len(ALL_SHAPES) >= 12


@pytest.mark.parametrize("shape", list(SYNTHETIC["machined"]))
def test_machined_creases_are_the_rims_not_the_cylinder_facets(shape):
    mesh = fam.build_shape(shape)
    angles = np.degrees(mesh.face_adjacency_angles)
    assert ((angles > 1) & (angles < 10)).sum() > 100  # the bores' facets are there ...
    sharp = angles[angles > EDGE_ANGLE_DEG]
    assert len(sharp) > 100 and sharp.min() > 80  # ... but only the 90-degree creases count
    assert fam.has_creases(shape)


def test_the_flange_edges_are_exactly_its_rims():
    """Every rim (top and bottom of the disc, the bore, six bolt holes) and nothing else:
    all of them lie in the two face planes and their length is the rims' circumference."""
    mesh = fam.build_shape("flange")
    segs = m.sharp_edge_segments(mesh, EDGE_ANGLE_DEG)
    z = segs[:, :, 2]
    assert np.allclose(np.abs(z), mesh.bounds[1, 2])
    diag = float(np.linalg.norm([0.9, 0.9, 0.1]))
    rims = 2 * 2 * np.pi * (0.45 + 0.13 + 6 * 0.03) / diag
    assert np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum() == pytest.approx(rims, rel=0.01)


@pytest.mark.parametrize("shape", list(SYNTHETIC["smooth"]))
def test_smooth_shapes_have_no_sharp_edge(shape):
    assert len(m.sharp_edge_segments(fam.build_shape(shape), EDGE_ANGLE_DEG)) == 0
    assert not fam.has_creases(shape)


def test_curved_faces_are_the_fillets_and_the_bore_not_the_flat_sides():
    """rounded_plate: four fillets and a bore are curved; the flat sides that the
    fillets meet at a tangent are not."""
    mesh = fam.build_shape("rounded_plate")
    curved = m.curved_faces(mesh)
    diag = float(np.linalg.norm([0.8, 0.55, 0.1]))
    expected = (4 * (np.pi / 2) * 0.02 * 0.1 + 2 * np.pi * 0.08 * 0.1) / diag**2
    assert mesh.area_faces[curved].sum() == pytest.approx(expected, rel=0.02)
    assert not m.curved_faces(fam.build_shape("hex_prism")).any()
    assert m.curved_faces(fam.build_shape("torus")).all()


# ------------------------------------------------------------------- cases
def test_family_case_names_take_defaults_and_are_canonical(tmp_path):
    case = cases.build_case("fam:flange", tmp_path, points=1000)
    assert case.name == "fam:flange:0.25:1:1000" and case.n == 1000 and case.target_points == 2000
    assert (case.kind, case.mode, case.noise_sigma, case.has_outliers) == ("sharp", "sharp", 0.0025, True)
    again = cases.build_case("fam:flange:0.25:1:1000", tmp_path)
    assert np.array_equal(case.points, again.points)
    clean = cases.build_case("famdn:torus:0:0:800", tmp_path)
    assert (clean.kind, clean.mode, clean.n, clean.facts["creases"]) == ("denoise", "denoise", 800, False)
    assert cases.build_case("fam:torus::0:800", tmp_path).noise_sigma == 0.0025
    with pytest.raises(ValueError, match="unknown shape"):
        cases.build_case("fam:nope", tmp_path)


def test_a_real_shape_is_the_real_case_in_the_family_mode(shared_data):
    case = cases.build_case("famdn:leg:::1000", shared_data)
    assert (case.name, case.kind, case.mode, case.mesh, case.n) == ("famdn:leg:::1000", "real", "denoise", None, 1000)


# ----------------------------------------------------------------- measures
def test_a_perfect_sample_has_nothing_far_and_no_spurious_edge(tmp_path):
    case = cases.build_case("fam:torus:0:0:3000", tmp_path)
    measures = evaluate(case, build_truth(case), case.points).measures
    assert measures["far_share"] == 0.0 and measures["outlier_share"] == 0.0
    assert measures["spurious_edge_share"] < 0.01
    assert measures["curved_surface"] == pytest.approx(0.0, abs=1e-9)
    assert measures["curved_normal_err"] < 6


def test_points_pushed_off_the_surface_are_all_far(tmp_path):
    case = cases.build_case("fam:torus:0:0:3000", tmp_path)
    pts, faces = cases.sample_uniform(case.mesh, 3000, seed=2)
    pushed = pts + 0.02 * case.mesh.face_normals[faces]
    assert evaluate(case, build_truth(case), pushed).measures["far_share"] == 1.0


def test_the_edge_detector_is_quiet_on_a_clean_torus_and_fires_on_a_cube():
    for n in (3000, 20_000):
        assert edge_like_share(perfect_sample("torus", n)) < 0.01
    cube = fam.normalised(trimesh.creation.box((1.0, 1.0, 1.0)))
    assert edge_like_share(cases.sample_uniform(cube, 20_000, seed=1)[0]) > 0.01


def test_curved_measures_leave_out_points_near_creases(tmp_path):
    case = cases.build_case("fam:flange:0:0:3000", tmp_path)
    truth = build_truth(case)
    measures = evaluate(case, truth, case.points).measures
    on_walls = case.mesh.area_faces[truth.curved].sum() / case.mesh.area * case.n
    # the walls are 0.078 high: a band of SHARP_RADIUS (0.015) at each rim is left out
    assert 0.4 * on_walls < measures["curved_points"] < 0.8 * on_walls
    assert "spurious_edge_share" not in measures  # a shape with creases has real edge points


# ------------------------------------------------------------ runner, report
def test_shape_and_method_lists_expand_families_and_the_engine_alias():
    assert shape_names("machined,torus") == ["counterbore_plate", "flange", "slot_block", "torus"]
    assert len(shape_names("all")) == len(ALL_SHAPES) + len(fam.REAL_SCANS)
    assert method_names("engine,ear") == ["input", "ours", "ear"]
    with pytest.raises(ValueError, match="unknown shape"):
        shape_names("cube")


def test_a_run_writes_a_record_per_case_and_method_and_a_report(tmp_path, capsys):
    out = tmp_path / "fam.json"
    args = ["--shapes", "hex_prism,capsule", "--methods", "input", "--points", "600", "--outliers", "0"]
    assert main([*args, "--out", str(out)]) == 0
    recs = json.loads(out.read_text())["records"]
    assert {(r["shape"], r["method"]) for r in recs} == {("hex_prism", "input"), ("capsule", "input")}
    assert all(r["status"] == "ok" and "seconds" in r and "far_share" in r["metrics"] for r in recs)
    assert main(["--report", "--out", str(out)]) == 0
    text = out.with_suffix(".md").read_text()
    assert "## planar" in text and "## smooth" in text and "hex_prism" in text
    assert text in capsys.readouterr().out


def record(family: str, case: str, method: str, **metrics: float) -> dict:
    return {"case": case, "family": family, "mode": "sharp", "method": method, "status": "ok", "metrics": metrics}


def test_the_summary_names_the_family_where_ours_is_worst():
    recs = [
        record("planar", "a", "ours", dist_mean=1.0),
        record("planar", "a", "ear", dist_mean=2.0),
        record("planar", "a", "jet", dist_mean=1.0),
        record("thin", "b", "ours", dist_mean=3.0),
        record("thin", "b", "ear", dist_mean=2.0),
    ]
    assert family_ratio(recs, "planar", "dist_mean", min) == 1.0
    assert family_ratio(recs, "thin", "dist_mean", min) == 1.5
    row = next(line for line in summary(recs) if line.startswith("| surface distance"))
    assert "| thin | 1.5 |" in row


def test_the_families_module_runs_the_benchmark_under_its_name():
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.quality.families", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: python -m benchmarks.quality.families")
