"""The report: markdown tables per case kind, the issue's criteria, and the figures of report_figures.py.

Everything here reads ``results.json`` and the saved output clouds only, so
``python -m benchmarks.quality --report-only`` rebuilds the report in seconds.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

from .evaluate import TAUS
from .methods import METHODS

KIND_ORDER = ("sharp", "sparse", "denoise", "real")
KIND_TITLES = {
    "sharp": "Sharp features (mode sharp)",
    "sparse": "Sparse regions (mode sparse)",
    "denoise": "Denoising (mode denoise)",
    "real": "Real scans (no ground truth)",
}

T0, T1 = (f"{t:g}" for t in TAUS)
#: (metric key, column header) per case kind; "ratio" is input IQR / this IQR.
COLUMNS: dict[str, list[tuple[str, str]]] = {
    "sharp": [
        ("n_eval", "points"),
        (f"f@{T0}", f"F@{T0}"),
        (f"precision@{T0}", "P"),
        (f"recall@{T0}", "R"),
        (f"f@{T1}", f"F@{T1}"),
        ("nerr_in_out", "normal err in+out (deg)"),
        ("nerr_out", "normal err out (deg)"),
        ("dist_mean", "dist mean"),
        ("dist_p95", "dist p95"),
        ("outlier_share", "outliers"),
        ("seconds", "s"),
    ],
    "sparse": [
        ("n_out", "points"),
        ("density_iqr", "density IQR"),
        ("ratio", "input IQR / IQR"),
        ("density_rel_iqr", "IQR / median"),
        ("coverage_p95", "coverage p95"),
        ("dist_mean", "dist mean"),
        ("dist_p95", "dist p95"),
        ("seconds", "s"),
    ],
    "denoise": [
        ("n_out", "points"),
        ("dist_mean", "dist mean"),
        ("dist_p95", "dist p95"),
        ("outlier_share", "outliers"),
        ("nerr_out", "sharp normal err (deg)"),
        (f"f@{T0}", f"F@{T0}"),
        ("seconds", "s"),
    ],
    "real": [
        ("n_out", "points"),
        ("density_iqr", "density IQR"),
        ("ratio", "input IQR / IQR"),
        ("density_rel_iqr", "IQR / median"),
        ("seconds", "s"),
    ],
}


def fmt(value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if abs(value) >= 1e5 or (0 < abs(value) < 1e-3):
        return f"{value:.3g}"
    if float(value).is_integer():
        return f"{int(value)}"
    return f"{value:.4g}"


def metric(row: dict[str, Any], key: str, input_row: dict[str, Any] | None) -> float | None:
    if row.get("status") != "ok":
        return None
    if key == "seconds":
        return round(row["seconds"], 1)
    if key == "ratio":
        if not input_row or input_row.get("status") != "ok":
            return None
        return input_row["metrics"]["density_iqr"] / row["metrics"]["density_iqr"]
    return row["metrics"].get(key)


def method_order(names: list[str]) -> list[str]:
    known = [n for n in METHODS if n in names]
    return known + sorted(n for n in names if n not in METHODS)


def kind_table(results: dict[str, Any], kind: str) -> list[str]:
    """One markdown table: rows = methods, columns = metrics (prefixed by case when a kind has several)."""
    names = [c for c, rec in results["cases"].items() if rec["kind"] == kind and c in results["runs"]]
    if not names:
        return []
    cols = COLUMNS[kind]
    header = ["method"] + [(f"{c}: {h}" if len(names) > 1 else h) for c in names for _, h in cols]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    methods = method_order(sorted({mm for c in names for mm in results["runs"][c]}))
    notes: list[str] = []
    for meth in methods:
        rows = [results["runs"][c].get(meth, {}) for c in names]
        # "not run on <kind> cases" is the design (README, Methods), not news
        notes += [
            f"- `{meth}` on `{c}`: {r['status']}: {r['reason']}"
            for c, r in zip(names, rows, strict=True)
            if r.get("status") in ("skipped", "failed") and not r["reason"].startswith("not run on")
        ]
        if not any(r.get("status") == "ok" for r in rows):
            continue
        cells = [meth]
        for c, row in zip(names, rows, strict=True):
            cells += [fmt(metric(row, key, results["runs"][c].get("input"))) for key, _ in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + ([""] + sorted(set(notes)) if notes else [])


def result_value(results: dict[str, Any], case: str, meth: str, key: str) -> float | None:
    row = results["runs"].get(case, {}).get(meth)
    if not row or row.get("status") != "ok":
        return None
    return metric(row, key, results["runs"][case].get("input"))


def _best(results: dict[str, Any], case: str, methods: tuple[str, ...], key: str, pick) -> float | None:
    values = [v for v in (result_value(results, case, mm, key) for mm in methods) if v is not None]
    return pick(values) if values else None


def criteria(results: dict[str, Any]) -> list[str]:
    """The issue's "what shows it is done", checked against the measured rows."""
    rows: list[tuple[str, float | None, float | None, bool | None]] = []
    below, above = (lambda a, b: a < b), (lambda a, b: a > b)

    def add(what: str, ours: float | None, ref: float | None, met=None) -> None:
        rows.append((what, ours, ref, None if met is None or ours is None or ref is None else met(ours, ref)))

    ears = ("ear", "ear-edge")
    for case, rec in results["cases"].items():
        if rec["kind"] == "sharp" and case in results["runs"]:
            add(
                f"{case}: edge F@{T0} above the best EAR's ({', '.join(ears)})",
                result_value(results, case, "ours", f"f@{T0}"),
                _best(results, case, ears, f"f@{T0}", max),
                above,
            )
            add(
                f"{case}: sharp-region normal error (in+out) below the best EAR's",
                result_value(results, case, "ours", "nerr_in_out"),
                _best(results, case, ears, "nerr_in_out", min),
                below,
            )
    if "sparse" in results["runs"]:
        add(
            "sparse: density IQR at least 2.5x tighter than the input's (input IQR / IQR)",
            result_value(results, "sparse", "ours", "ratio"),
            2.5,
            lambda a, b: a >= b,
        )
        add(
            "sparse: no holes (coverage p95 not above the input's)",
            result_value(results, "sparse", "ours", "coverage_p95"),
            result_value(results, "sparse", "input", "coverage_p95"),
            lambda a, b: a <= b,
        )
        add(
            "sparse: ours' input IQR / IQR vs WLOP's (the paper: WLOP about 1, no tightening)",
            result_value(results, "sparse", "ours", "ratio"),
            result_value(results, "sparse", "wlop", "ratio"),
            above,
        )
    smoothers = ("bilateral", "jet", "wlop")
    for case, rec in results["cases"].items():
        if rec["kind"] == "denoise" and case in results["runs"]:
            add(
                f"{case}: mean distance to the surface below the best CGAL smoother's ({', '.join(smoothers)})",
                result_value(results, case, "ours", "dist_mean"),
                _best(results, case, smoothers, "dist_mean", min),
                below,
            )
    lines = ["| criterion | ours | reference | ours / reference | met |", "|---|---|---|---|---|"]
    for what, ours, ref, ok in rows:
        ratio = ours / ref if ours is not None and ref else None
        lines.append(
            f"| {what} | {fmt(ours)} | {fmt(ref)} | {fmt(ratio)} | {'-' if ok is None else ('yes' if ok else 'no')} |"
        )
    return lines


# ------------------------------------------------------------------ markdown
def markdown(results: dict[str, Any], figs: dict[str, list[Path]], fig_prefix: str, command: str) -> str:
    made_by = results.get("commands") or ["(not recorded)"]
    lines = [
        "# Quality benchmark report",
        "",
        "Rows made by " + "; ".join(f"`{c}`" for c in made_by) + f"; this page written by `{command}`.",
        "Definitions of every measure: [README.md](README.md) in `benchmarks/quality/`.",
        "Distances are fractions of the bounding-box diagonal.",
        "",
    ]
    lines += run_summary(results)
    lines += ["", "## The issue's criteria", ""] + criteria(results)
    for kind in KIND_ORDER:
        table = kind_table(results, kind)
        if not table:
            continue
        lines += ["", f"## {KIND_TITLES[kind]}", ""]
        for case, rec in results["cases"].items():
            if rec["kind"] == kind and case in results["runs"]:
                lines.append(
                    f"- `{case}`: {rec['description']}; {rec['n']} input points, target {rec['target_points']}"
                )
        lines += [""] + table + [""]
        for case, rec in results["cases"].items():
            if rec["kind"] == kind:
                lines += [f"![{p.stem}]({fig_prefix}{p.name})" for p in figs.get(case, [])]
    if results.get("skipped_cases"):
        lines += ["", "## Skipped cases", ""] + [f"- `{c}`: {r}" for c, r in results["skipped_cases"].items()]
    lines += ["", "## Engine runs", ""] + engine_runs(results)
    curves = Path(__file__).resolve().parent / "CURVES.md"
    if curves.is_file():
        lines += [
            "",
            "## Learning curves (quality against training time)",
            "",
            "From `python -m benchmarks.quality.curve`; see its section in README.md.",
            "",
            curves.read_text().strip().replace("](figures/", f"]({fig_prefix}"),
        ]
    return "\n".join(lines) + "\n"


def run_summary(results: dict[str, Any]) -> list[str]:
    rows = [r for runs in results["runs"].values() for r in runs.values() if "env" in r]
    if not rows:
        return []
    env = rows[-1]["env"]
    budgets = sorted({r["settings"]["budget"] for r in rows})
    whens = sorted(r["when"] for r in rows)
    return [
        f"Rows made {whens[0]} .. {whens[-1]}; engine budget(s) {', '.join(fmt(b) for b in budgets)} s;",
        f"{env['cpus']} CPUs, {env['machine']}; python {env['python']}, numpy {env['numpy']},",
        f"scipy {env['scipy']}, trimesh {env['trimesh']}, torch {env['torch']}, cgal {env['cgal']}.",
    ]


def engine_runs(results: dict[str, Any]) -> list[str]:
    lines = [
        "| case | method | stop reason | iterations | train s | total s | budget s | overrides |",
        "|---|---|---|---|---|---|---|---|",
    ]
    found = False
    for case, runs in results["runs"].items():
        for meth, r in runs.items():
            info = r.get("info") or {}
            if r.get("status") == "ok" and "iterations" in info:
                found = True
                lines.append(
                    f"| {case} | {meth} | {info['stop_reason']} | {info['iterations']} | "
                    f"{fmt(info['train_seconds'])} | {fmt(r['seconds'])} | {fmt(r['settings']['budget'])} | "
                    f"{info.get('overrides') or '-'} |"
                )
    return lines if found else ["No engine run in these results."]


def write_report(results: dict[str, Any], out: Path, command: str, publish: Path | None = None) -> Path:
    """``<out>/REPORT.md`` + ``<out>/figures``; with ``publish``, the same into that folder."""
    from .report_figures import figures  # matplotlib, only when figures are made

    figs = figures(results, out, out / "figures")
    path = out / "REPORT.md"
    path.write_text(markdown(results, figs, "figures/", command))
    if publish is not None:
        dest = publish / "figures"
        dest.mkdir(parents=True, exist_ok=True)
        for paths in figs.values():
            for p in paths:
                shutil.copyfile(p, dest / p.name)
        (publish / "REPORT.md").write_text(markdown(results, figs, "figures/", command))
    return path
