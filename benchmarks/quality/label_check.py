"""How well the sharp labels find the true edges of the benchmark's sharp cases.

    python -m benchmarks.quality.label_check                       # the engine's labels
    python -m benchmarks.quality.label_check --radii 0.005,0.02    # precision at wider bands
    python -m benchmarks.quality.label_check --candidates          # crease scores beside the paper's

A labelled point is a true positive when its foot on the mesh lies within
``radius`` (default 0.5% of the diagonal) of a sharp edge (faces meeting at
30 degrees or more). Precision: share of the labelled points that are near
an edge; recall: share of the near-edge points that are labelled. The
share of positives is what p_T asks the targets to be made of, so
precision says how edge-rich a target drawn with p_T = 0.85 really is.

Any neighbourhood score marks a *band* around an edge about as wide as the
neighbourhood (the k-th neighbour's distance, printed): precision at a
radius much smaller than that band is low by construction, whatever the
score. ``--candidates`` ranks scores that tell creases from smooth
curvature (surface variation at two scales, difference of normals, the
neighbours' normal tensor) by precision at fixed recall, with the paper's
angle sum among them.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from . import cases as cases_mod
from . import metrics as m
from .evaluate import EDGE_ANGLE_DEG, EDGE_SPACING


def _case_points(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The case's inliers (input and unit frame) and each one's distance to the nearest true edge."""
    from selfsample.frame import fit_frame
    from selfsample.outliers import inlier_mask

    case = cases_mod.build_case(name, cases_mod.data_dir())
    surface = m.SurfaceIndex(case.mesh, seed=case.seed)
    edges = m.sample_segments(m.sharp_edge_segments(case.mesh, EDGE_ANGLE_DEG), EDGE_SPACING)
    unit = fit_frame(case.points).to_unit(case.points)
    keep = inlier_mask(unit)
    pts, unit = case.points[keep], unit[keep]
    _, _, foot = surface.closest(pts)
    return pts, unit, cKDTree(edges).query(foot)[0]


def _pca(points: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nb = points[idx]
    nb = nb - nb.mean(axis=1, keepdims=True)
    w, v = np.linalg.eigh(nb.transpose(0, 2, 1) @ nb)
    return w, v[:, :, 0]


def candidate_scores(unit: np.ndarray, k: int) -> dict[str, np.ndarray]:
    """Per-point edge scores (higher: more crease-like), thresholded at their mean as the paper's."""
    from selfsample.labels import sharpness_from_neighbours

    tree = cKDTree(unit)
    small, large = max(8, k // 2 - 4), 2 * k + 20
    idx_s, idx_k, idx_l = (tree.query(unit, n)[1] for n in (small, k, large))
    (_, n_s), (w_k, n_k), (w_l, n_l) = _pca(unit, idx_s), _pca(unit, idx_k), _pca(unit, idx_l)
    variation_k, variation_l = w_k[:, 0] / w_k.sum(1), w_l[:, 0] / w_l.sum(1)
    tensor = n_s[idx_k].transpose(0, 2, 1) @ n_s[idx_k]
    eig = np.linalg.eigvalsh(tensor)
    don = 1.0 - np.abs(np.einsum("ij,ij->i", n_k, n_l))
    return {
        "paper (angle sum)": sharpness_from_neighbours(n_k, idx_k),
        "surface variation": variation_k,
        # a crease keeps its variation as the scale grows, curvature grows it, noise shrinks it
        "variation / scale growth": variation_l / np.maximum(variation_l / np.maximum(variation_k, 1e-12), 1.0),
        "difference of normals (max)": don[idx_k].max(1),
        "normal tensor 2nd/1st": eig[:, 1] / eig[:, 2],
    }


def precision_recall(labels: np.ndarray, near: np.ndarray) -> tuple[float, float]:
    tp = float(np.sum(labels & near))
    return tp / max(labels.sum(), 1), tp / max(near.sum(), 1)


def precision_at_recall(score: np.ndarray, near: np.ndarray, recall: float) -> tuple[float, float]:
    """(precision, share labelled) of the top-scored points that reach ``recall``."""
    hits = np.cumsum(near[np.argsort(-score)])
    j = int(np.searchsorted(hits, recall * near.sum()))
    return hits[j] / (j + 1), (j + 1) / len(score)


def engine_table(names: list[str], radii: list[float], k: int) -> None:
    from selfsample.labels import label_points

    print("| case | points | k-th neighbour (median) | labelled sharp | radius | near an edge | precision | recall |")
    print("|---|---|---|---|---|---|---|---|")
    for name in names:
        pts, unit, dist = _case_points(name)
        labels = label_points(unit, "sharp", k, 0)
        band = float(np.median(cKDTree(pts).query(pts, k)[0][:, -1]))
        for r in radii:
            near = dist <= r
            p, rec = precision_recall(labels, near)
            print(
                f"| {name} | {len(pts)} | {band:.4f} | {labels.mean():.1%} | {r:g} | {near.mean():.1%} | "
                f"{p:.1%} | {rec:.1%} |"
            )


def candidates_table(names: list[str], radius: float, k: int) -> None:
    print("| case | score | at its mean: labelled | precision | recall | precision at recall 0.8 / 0.9 |")
    print("|---|---|---|---|---|---|")
    for name in names:
        _, unit, dist = _case_points(name)
        near = dist <= radius
        for label, score in candidate_scores(unit, k).items():
            lab = score > score.mean()
            p, rec = precision_recall(lab, near)
            at = [precision_at_recall(score, near, r)[0] for r in (0.8, 0.9)]
            print(f"| {name} | {label} | {lab.mean():.1%} | {p:.1%} | {rec:.1%} | {at[0]:.1%} / {at[1]:.1%} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.quality.label_check",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--cases", default="sharp,denoise-0.5,denoise-1.0")
    p.add_argument("--radii", default="0.005", help="comma-separated edge distances (unit diagonal)")
    p.add_argument("--k", type=int, default=40)
    p.add_argument("--candidates", action="store_true", help="compare crease scores at the first radius")
    args = p.parse_args(argv)
    names = args.cases.split(",")
    radii = [float(r) for r in args.radii.split(",")]
    run: Callable[[], None] = (
        (lambda: candidates_table(names, radii[0], args.k))
        if args.candidates
        else (lambda: engine_table(names, radii, args.k))
    )
    run()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
