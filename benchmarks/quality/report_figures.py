"""The quality report's figures: views of every output, density boxes, normal-error bars.

Each reads ``results.json`` and the saved output clouds only (see report.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from . import metrics as m
from .evaluate import DENSITY_K, OUTLIER_FLOOR, OUTLIER_SIGMAS
from .report import method_order, result_value


def _load(out: Path, case: str, meth: str) -> np.ndarray | None:
    path = out / "outputs" / case / f"{meth}.npy"
    return np.load(path).astype(np.float64) if path.is_file() else None


def _ok_methods(results: dict[str, Any], case: str) -> list[str]:
    runs = results["runs"].get(case, {})
    return method_order([mm for mm, r in runs.items() if r.get("status") == "ok"])


def density_boxplot(results: dict[str, Any], out: Path, case: str, path: Path) -> Path | None:
    import matplotlib.pyplot as plt

    n = results["cases"][case]["n"]
    names, data = [], []
    for meth in _ok_methods(results, case):
        pts = _load(out, case, meth)
        if pts is not None and len(pts) > DENSITY_K:
            names.append(meth)
            data.append(m.knn_density(m.random_subset(pts, n, 0), DENSITY_K))
    if not data:
        return None
    fig, ax = plt.subplots(figsize=(1.1 * len(data) + 2, 3.2), dpi=90)
    ax.boxplot(data, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=20)
    ax.set_yscale("log")
    ax.set_ylabel(f"k / max kNN^3 (k={DENSITY_K})")
    ax.set_title(f"{case}: density at the input's size (smaller box = more uniform)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def normal_error_bars(results: dict[str, Any], case: str, path: Path) -> Path | None:
    import matplotlib.pyplot as plt

    names = [mm for mm in _ok_methods(results, case) if result_value(results, case, mm, "nerr_in_out") is not None]
    if not names:
        return None
    a = [result_value(results, case, mm, "nerr_in_out") for mm in names]
    b = [result_value(results, case, mm, "nerr_out") for mm in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(1.1 * len(names) + 2, 3.2), dpi=90)
    ax.bar(x - 0.2, a, 0.4, label="input + output")
    ax.bar(x + 0.2, b, 0.4, label="output alone")
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel("median PCA normal error (deg)")
    ax.set_title(f"{case}: normals at input points near sharp edges")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _colours(
    results: dict[str, Any], out: Path, case: str, meth: str, pts: np.ndarray, idx: np.ndarray, by_distance: bool
):
    """Distance to the true surface (noise shows), or log density (sparse regions show)."""
    rec = results["cases"][case]
    if by_distance:
        dist = np.load(out / "outputs" / case / f"{meth}.dist.npy")
        limit = OUTLIER_SIGMAS * rec["noise_sigma"] if rec["noise_sigma"] > 0 else OUTLIER_FLOOR
        return dist[idx], 0.0, limit, "viridis", "distance to the true surface (yellow = 3 sigma or more)"
    dens = np.log10(m.knn_density(pts[idx], DENSITY_K))
    return dens, None, None, "coolwarm_r", "log density (red = sparse)"


def render(results: dict[str, Any], out: Path, case: str, path: Path, per_panel: int = 4000) -> Path | None:
    """Scatter views of input and every output in the input's two widest
    principal planes (a plan view and an edge-on view).

    Axes and colour scales are shared by all panels (set from the input, its
    0.5-99.5% range so outliers do not shrink the picture) and every panel
    shows the same number of random points, so panels compare directly.
    """
    import matplotlib.pyplot as plt

    clouds = {mm: _load(out, case, mm) for mm in _ok_methods(results, case)}
    clouds = {k: v for k, v in clouds.items() if v is not None and len(v) > DENSITY_K}
    if "input" not in clouds:
        return None
    ref = clouds["input"]
    centre = np.median(ref, axis=0)
    _, _, vt = np.linalg.svd(ref - centre, full_matrices=False)
    views = [(vt[0], vt[1]), (vt[0], vt[2])]
    rng = np.random.default_rng(1)
    picks = {k: np.sort(rng.choice(len(v), min(per_panel, len(v)), replace=False)) for k, v in clouds.items()}
    by_distance = results["cases"][case]["kind"] in ("sharp", "denoise") and all(
        (out / "outputs" / case / f"{mm}.dist.npy").is_file() for mm in clouds
    )
    ref_c, lo, hi, cmap, label = _colours(results, out, case, "input", ref, picks["input"], by_distance)
    if lo is None:
        lo, hi = np.percentile(ref_c, [2, 98])
    fig, axes = plt.subplots(2, len(clouds), figsize=(2.1 * len(clouds), 4.0), dpi=72, squeeze=False)
    for j, (meth, pts) in enumerate(clouds.items()):
        sub = pts[picks[meth]] - centre
        colour = _colours(results, out, case, meth, pts, picks[meth], by_distance)[0]
        for i, (u, v) in enumerate(views):
            ax = axes[i, j]
            ax.scatter(sub @ u, sub @ v, s=0.6, c=colour, cmap=cmap, vmin=lo, vmax=hi, linewidths=0)
            ax.set_xlim(*np.percentile((ref - centre) @ u, [0.5, 99.5]) * 1.08)
            ax.set_ylim(*np.percentile((ref - centre) @ v, [0.5, 99.5]) * 1.08)
            ax.set_aspect("equal")
            ax.set_xticks([]), ax.set_yticks([])
            if i == 0:
                ax.set_title(meth, fontsize=9)
    fig.suptitle(f"{case}: {per_panel} random points per panel; colour = {label}", fontsize=9)
    fig.tight_layout()
    save_small(fig, path)
    plt.close(fig)
    return path


#: Figures are committed: each PNG stays below this many bytes.
MAX_PNG_BYTES = 290_000


def save_small(fig, path: Path) -> None:
    """Save at the highest of a few resolutions that keeps the file under MAX_PNG_BYTES."""
    for dpi in (72, 64, 56, 48):
        fig.savefig(path, dpi=dpi)
        if path.stat().st_size <= MAX_PNG_BYTES:
            return


def figures(results: dict[str, Any], out: Path, folder: Path) -> dict[str, list[Path]]:
    import matplotlib

    matplotlib.use("Agg")
    folder.mkdir(parents=True, exist_ok=True)
    made: dict[str, list[Path]] = {}
    for case, rec in results["cases"].items():
        if case not in results["runs"]:
            continue
        figs = [render(results, out, case, folder / f"{case}-views.png")]
        if rec["kind"] in ("sparse", "real", "sharp"):
            figs.append(density_boxplot(results, out, case, folder / f"{case}-density.png"))
        if rec["kind"] in ("sharp", "denoise"):
            figs.append(normal_error_bars(results, case, folder / f"{case}-normals.png"))
        made[case] = [f for f in figs if f is not None]
    return made
