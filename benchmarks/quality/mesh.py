"""Meshes of the consolidated cloud against the same reconstruction of the raw scan.

    python -m benchmarks.quality.mesh --budget 300 --out bench-out/mesh
    python -m benchmarks.quality.mesh --shapes flange,torus --budget 60   # a quick look

One shape per family (``--shapes`` for others), each as its family case
(20k points, noise and outliers as ``cases.make_family`` adds them). The
engine consolidates it at defaults (sharp mode, ``--budget`` seconds); then
every method of :mod:`selfsample.mesh` reconstructs both the raw input and
the consolidated cloud, each in a child process so its time and peak memory
are its own. ``poisson`` is a candidate measured here and not shipped:
MeshLab's screened Poisson (``pip install -e ".[mesh-bench]"``), at depth 8, over the
engine's oriented output normals, and over the raw input's normals as the
engine estimates and orients them. Against the true mesh (the unit-diagonal
frame) it reports:

* Chamfer: the mean of the two directed mean distances (mesh to truth over
  50k area samples of the mesh, truth to mesh over 50k of the truth);
* Hausdorff: the larger of the two directed maxima, and its 99th percentile
  (one stray triangle sets the maximum);
* edge F at ``tau``: recall is the share of the truth's sharp-edge samples
  (dihedral > 30 degrees) within ``tau`` of a sharp edge of the mesh,
  precision the share of the mesh's sharp-edge samples within ``tau`` of a
  true one (so a noisy mesh, sharp everywhere, scores low);
* watertight, faces, seconds and peak RSS.

Rows go to ``<out>/mesh.jsonl`` and meshes to ``<out>/meshes/``; the table
is printed and, with ``--publish``, written to ``benchmarks/quality/MESH.md``
with a picture of every shape's meshes (``figures/mesh-<shape>.png``).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import multiprocessing
import time
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from .cases import build_case, data_dir
from .methods import RunSettings, consolidate_case
from .metrics import SurfaceIndex, sample_segments, sharp_edge_segments
from .report_figures import save_small

SHAPES = ("stepped_block", "flange", "rounded_plate", "ribbed_box", "torus")
METHODS = ("advancing_front", "alpha_wrap", "poisson")
#: Screened Poisson's octree depth (MeshLab's default): a 256^3 grid, cells of
#: about 0.4% of the part's size, near the families' noise.
POISSON_DEPTH = 8
SAMPLES = 50_000
TAU = 0.005
EDGE_SPACING = 0.002
PUBLISHED = Path(__file__).with_name("MESH.md")


def screened_poisson(points: np.ndarray, normals: np.ndarray) -> trimesh.Trimesh:
    import pymeshlab

    meshes = pymeshlab.MeshSet()
    meshes.add_mesh(pymeshlab.Mesh(vertex_matrix=points, v_normals_matrix=normals))
    meshes.generate_surface_reconstruction_screened_poisson(depth=POISSON_DEPTH, preclean=True)
    m = meshes.current_mesh()
    return trimesh.Trimesh(vertices=m.vertex_matrix(), faces=m.face_matrix(), process=False)


def _reconstruct_child(points: np.ndarray, normals: np.ndarray, method: str, out: Any) -> None:
    from selfsample.mesh import reconstruct

    started = time.perf_counter()
    if method == "poisson":
        mesh = screened_poisson(points, normals)
    else:
        mesh = reconstruct(points, method)  # type: ignore[arg-type]
    seconds = time.perf_counter() - started
    # VmHWM, not ru_maxrss: Linux carries ru_maxrss over exec, so a spawned
    # child would report its parent's peak at the fork
    status = Path("/proc/self/status").read_text()
    peak = int(status.split("VmHWM:")[1].split()[0]) / 1024
    out.send((np.asarray(mesh.vertices), np.asarray(mesh.faces), seconds, peak))


def reconstruct_measured(points: np.ndarray, normals: np.ndarray, method: str) -> tuple[trimesh.Trimesh, float, float]:
    """The mesh, its seconds and the child's peak RSS in MiB (the child imports only what it needs)."""
    context = multiprocessing.get_context("spawn")
    receive, send = context.Pipe(duplex=False)
    child = context.Process(target=_reconstruct_child, args=(points, normals, method, send))
    child.start()
    vertices, faces, seconds, peak = receive.recv()
    child.join()
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False), seconds, peak


def mesh_scores(mesh: trimesh.Trimesh, truth: trimesh.Trimesh, truth_index: SurfaceIndex) -> dict[str, Any]:
    to_truth = truth_index.distance(trimesh.sample.sample_surface(mesh, SAMPLES, seed=1)[0])
    # small chunks: a mesh of the raw scan has long faces to its outliers, and every query
    # tests each face whose circumcircle could hold a nearer point (24 GB in one chunk of 20k)
    from_truth = SurfaceIndex(mesh).closest(trimesh.sample.sample_surface(truth, SAMPLES, seed=2)[0], chunk=1000)[0]
    both = np.concatenate([to_truth, from_truth])
    true_edges = sample_segments(sharp_edge_segments(truth), EDGE_SPACING)
    mesh_edges = sample_segments(sharp_edge_segments(mesh), EDGE_SPACING)
    if len(mesh_edges):
        recall = float(np.mean(cKDTree(mesh_edges).query(true_edges)[0] <= TAU)) if len(true_edges) else 1.0
        precision = float(np.mean(cKDTree(true_edges).query(mesh_edges)[0] <= TAU)) if len(true_edges) else 0.0
    else:
        recall, precision = 0.0, 1.0
    f = 0.0 if recall + precision == 0 else 2 * recall * precision / (recall + precision)
    return {
        "chamfer": float((to_truth.mean() + from_truth.mean()) / 2),
        "hausdorff": float(both.max()),
        "hausdorff_p99": float(np.percentile(both, 99)),
        "edge_recall": recall,
        "edge_precision": precision,
        "edge_f": f,
        "watertight": bool(mesh.is_watertight),
        "faces": len(mesh.faces),
    }


def input_normals(points: np.ndarray) -> np.ndarray:
    """The raw scan's normals as the engine estimates and orients its own output's."""
    from selfsample.labels import estimate_normals
    from selfsample.orient import orient_normals
    from selfsample.output import NORMAL_K

    return orient_normals(points, estimate_normals(points, NORMAL_K))


def run_shape(shape: str, budget: float, methods: list[str], seed: int, out: Path) -> list[dict[str, Any]]:
    """The shape's rows, each appended to ``<out>/mesh.jsonl`` as it is measured."""
    case = build_case(f"fam:{shape}", data_dir())
    assert case.mesh is not None
    result = consolidate_case(case, RunSettings(budget=budget, seed=seed), case.mode)
    truth_index = SurfaceIndex(case.mesh)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    case.mesh.export(out / "meshes" / f"{shape}-truth.ply")
    rows = []
    clouds = (("input", case.points, input_normals(case.points)), ("consolidated", result.points, result.normals))
    for cloud_name, cloud, normals in clouds:
        for method in methods:
            mesh, seconds, peak = reconstruct_measured(cloud, normals, method)
            mesh.export(out / "meshes" / f"{shape}-{cloud_name}-{method}.ply")
            rows.append(
                {
                    "shape": shape,
                    "cloud": cloud_name,
                    "method": method,
                    "points": len(cloud),
                    "seconds": round(seconds, 2),
                    "peak_rss_mb": round(peak, 1),
                    "budget": budget,
                    "iterations": result.iterations if cloud_name == "consolidated" else None,
                    **mesh_scores(mesh, case.mesh, truth_index),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
            with open(out / "mesh.jsonl", "a") as log:
                log.write(json.dumps(rows[-1]) + "\n")
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| shape | method | cloud | Chamfer | Hausdorff (p99) | edge F@0.005 (P / R) | watertight | faces | s | MiB |\n"
        "|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['shape']} | {r['method']} | {r['cloud']} | {r['chamfer']:.5f} | {r['hausdorff']:.4f} "
            f"({r['hausdorff_p99']:.4f}) | {r['edge_f']:.3f} ({r['edge_precision']:.2f} / {r['edge_recall']:.2f}) "
            f"| {'yes' if r['watertight'] else 'no'} | {r['faces']:,} | {r['seconds']:.1f} | {r['peak_rss_mb']:.0f} |"
        )
    return "\n".join(lines)


def picture(shape: str, methods: list[str], meshes: Path, path: Path) -> Path | None:
    """The true mesh beside each method's mesh of the input (top) and of the
    consolidated cloud (below), all from one viewpoint, shaded by facet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    truth_file = meshes / f"{shape}-truth.ply"
    if not truth_file.is_file():
        return None
    truth = trimesh.load(truth_file, force="mesh")
    centre, size = truth.bounds.mean(axis=0), float(np.ptp(truth.bounds, axis=0).max())
    light = np.array([0.4, -0.5, 0.75]) / np.linalg.norm([0.4, -0.5, 0.75])
    fig = plt.figure(figsize=(2.4 * (len(methods) + 1), 4.8))
    panels = [(0, "truth", truth_file)] + [
        (row * (len(methods) + 1) + 1 + j, f"{cloud}: {method}", meshes / f"{shape}-{cloud}-{method}.ply")
        for row, cloud in enumerate(("input", "consolidated"))
        for j, method in enumerate(methods)
    ]
    for at, title, file in panels:
        ax = fig.add_subplot(2, len(methods) + 1, at + 1, projection="3d")
        ax.set_axis_off()
        ax.set_title(title, fontsize=8)
        if not file.is_file():
            continue
        mesh = trimesh.load(file, force="mesh", process=False)
        shade = 0.25 + 0.7 * np.abs(mesh.face_normals @ light)
        faces = Poly3DCollection((mesh.triangles - centre) / size, linewidths=0)
        faces.set_facecolor(np.column_stack([shade * 0.55, shade * 0.7, shade * 0.9, np.ones_like(shade)]))
        ax.add_collection3d(faces)
        for set_lim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
            set_lim(-0.38, 0.38)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=30, azim=-60)
    fig.suptitle(
        f"{shape}: the true mesh, and each reconstruction of the input and of the consolidated cloud", fontsize=9
    )
    fig.tight_layout()
    save_small(fig, path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shapes", default=",".join(SHAPES))
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--budget", type=float, default=300.0, help="the engine's training seconds per shape")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("bench-out/mesh"))
    parser.add_argument("--publish", action="store_true", help=f"write the table to {PUBLISHED.name}")
    parser.add_argument("--report-only", action="store_true", help="rebuild the table from <out>/mesh.jsonl")
    args = parser.parse_args(argv)
    if "poisson" in args.methods.split(",") and not args.report_only and importlib.util.find_spec("pymeshlab") is None:
        parser.error('poisson needs pymeshlab: pip install -e ".[mesh-bench]" (or leave it out of --methods)')
    log_path = args.out / "mesh.jsonl"
    if args.report_only:
        rows = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    else:
        args.out.mkdir(parents=True, exist_ok=True)
        rows = []
        for shape in args.shapes.split(","):
            rows += run_shape(shape, args.budget, args.methods.split(","), args.seed, args.out)
    text = table(rows)
    print(text)
    if args.publish:
        budgets = ", ".join(sorted({f"{r['budget']:g}" for r in rows}))
        methods = list(dict.fromkeys(r["method"] for r in rows))
        pictures = []
        for shape in dict.fromkeys(r["shape"] for r in rows):
            path = picture(shape, methods, args.out / "meshes", PUBLISHED.parent / "figures" / f"mesh-{shape}.png")
            if path is not None:
                pictures.append(f"![{shape}](figures/{path.name})")
        PUBLISHED.write_text(
            "# Meshes: the consolidated cloud against the raw scan\n\n"
            f"`python -m benchmarks.quality.mesh --budget {budgets}`: one shape per family, 20k points with the "
            "family's noise and outliers; the engine at defaults for that many seconds of training, then each "
            "reconstruction of the raw input and of the consolidated cloud (poisson, MeshLab's screened Poisson, is "
            "measured here only; see the module's docstring for the "
            "measures; distances in the unit-diagonal frame).\n\n" + text + "\n\n" + "\n".join(pictures) + "\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
