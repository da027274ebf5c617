"""The scaling benchmark's page: per-step times, memory and quality per size, and a log-log plot."""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

STEPS = ("outliers", "labels", "training", "synthesis", "post_filter", "orientation", "writing")
QUALITY = (("nerr_out", "sharp normal err (deg)", "{:.1f}"), ("dist_mean", "surface dist", "{:.5f}"))


def _sorted(rows: dict[str, Any]) -> list[tuple[str, int, dict[str, Any]]]:
    out = []
    for key, row in rows.items():
        shape, n = key.rsplit(":", 1)
        out.append((shape, int(n), row))
    return sorted(out, key=lambda r: (r[0], r[1]))


def markdown(rows: dict[str, Any]) -> str:
    lines = [
        "# Scaling: one part at growing scan sizes, at defaults",
        "",
        "Made by `python -m benchmarks.speed.scaling` (see its docstring); "
        f"{platform.platform()}, {_cpus()} CPUs. Seconds of wall time per step, from the engine's "
        "progress events; peak RSS of the run's own process; quality against the part's mesh "
        "(distances are fractions of the bounding-box diagonal); load: the 1-minute load average when the "
        "row finished, its own work included.",
        "",
        "| part | input points | output points | " + " | ".join(STEPS) + " | total s | longest silence s | "
        "peak RSS GB | EAR s | EAR peak RSS GB | load |",
        "|" + "---|" * (len(STEPS) + 10),
    ]
    for shape, n, row in _sorted(rows):
        e = row["engine"]
        steps = " | ".join(f"{e['steps'].get(s, 0.0):.1f}" for s in STEPS)
        ear = row.get("ear", {})
        ear_s = f"{ear['seconds']:.0f}" if ear else "–"
        ear_m = f"{ear['peak_rss_gb']:.2f}" if ear else "–"
        lines.append(
            f"| {shape} | {n:,} | {e['points_out']:,} | {steps} | {e['seconds']:.0f} | {e['longest_silence']:.1f} | "
            f"{e['peak_rss_gb']:.2f} | {ear_s} | {ear_m} | {row.get('load', 0):.2f} |"
        )
    lines += ["", "| part | input points | " + " | ".join(f"{h}: input / ours / EAR" for _, h, _ in QUALITY) + " |"]
    lines.append("|---|---|" + "---|" * len(QUALITY))
    for shape, n, row in _sorted(rows):
        cells = []
        for key, _, fmt in QUALITY:
            vals = [row.get(m, {}).get("quality", {}).get(key) for m in ("input", "engine", "ear")]
            cells.append(" / ".join("–" if v is None else fmt.format(v) for v in vals))
        lines.append(f"| {shape} | {n:,} | " + " | ".join(cells) + " |")
    lines += ["", "![time and memory against input size](scaling.png)", ""]
    return "\n".join(lines)


def plot(rows: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = _sorted(rows)
    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(10, 4))
    for method, style in (("engine", "o-"), ("ear", "s--")):
        pts = [(n, row[method]) for _, n, row in data if method in row]
        if not pts:
            continue
        ns = [n for n, _ in pts]
        ax_t.loglog(ns, [r["seconds"] for _, r in pts], style, label=method)
        ax_m.loglog(ns, [r["peak_rss_gb"] for _, r in pts], style, label=method)
    for ax, label in ((ax_t, "wall time (s)"), (ax_m, "peak RSS (GB)")):
        ax.set_xlabel("input points")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0))
