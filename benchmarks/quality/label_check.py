"""How well the sharp labels find the true edges of the benchmark's sharp cases.

    python -m benchmarks.quality.label_check            # sharp, denoise-0.5, denoise-1.0 (fandisk)

A labelled point is a true positive when its foot on the mesh lies within
``radius`` (0.5% of the diagonal) of a sharp edge (faces meeting at 30
degrees or more). Precision: share of the labelled points that are near an
edge; recall: share of the near-edge points that are labelled. The share
of positives is what p_T asks the targets to be made of, so precision says
how edge-rich a target drawn with p_T = 0.85 really is.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from . import cases as cases_mod
from . import metrics as m
from .evaluate import EDGE_ANGLE_DEG, EDGE_SPACING


def check(name: str, radius: float, k: int) -> dict[str, float]:
    from selfsample.frame import fit_frame
    from selfsample.labels import label_points
    from selfsample.outliers import inlier_mask

    case = cases_mod.build_case(name, cases_mod.data_dir())
    surface = m.SurfaceIndex(case.mesh, seed=case.seed)
    edges = m.sample_segments(m.sharp_edge_segments(case.mesh, EDGE_ANGLE_DEG), EDGE_SPACING)
    unit = fit_frame(case.points).to_unit(case.points)
    keep = inlier_mask(unit)
    pts, unit = case.points[keep], unit[keep]
    _, _, foot = surface.closest(pts)
    near = cKDTree(edges).query(foot)[0] <= radius
    labels = label_points(unit, "sharp", k, 0)
    tp = float(np.sum(labels & near))
    return {"points": len(pts), "labelled": float(labels.mean()), "near_edge": float(near.mean()),
            "precision": tp / max(labels.sum(), 1), "recall": tp / max(near.sum(), 1)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.quality.label_check", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", default="sharp,denoise-0.5,denoise-1.0")
    p.add_argument("--radius", type=float, default=0.005)
    p.add_argument("--k", type=int, default=40)
    args = p.parse_args(argv)
    print("| case | points | labelled sharp | within radius of a true edge | precision | recall |")
    print("|---|---|---|---|---|---|")
    for name in args.cases.split(","):
        r = check(name, args.radius, args.k)
        print(f"| {name} | {r['points']} | {r['labelled']:.1%} | {r['near_edge']:.1%} | "
              f"{r['precision']:.1%} | {r['recall']:.1%} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
