"""Markdown for the shape-family benchmark: a table per family, the worst-family ratios.

Reads only the records that :mod:`benchmarks.quality.family_bench` writes (one
per case x method, the shape of a ``results.json`` row plus the case's
family, shape and input settings), so a report is rebuilt in a second from
the JSON. Cells are formatted by :mod:`benchmarks.quality.report`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

from .evaluate import FAR_DISTANCE, TAUS
from .families import family_shapes
from .report import fmt, method_order, metric

T0 = f"{TAUS[0]:g}"
#: (metric key, column header) of every family table.
COLUMNS: list[tuple[str, str]] = [
    (f"f@{T0}", f"edge F@{T0}"),
    ("nerr_in_out", "sharp normal err (deg)"),
    ("dist_mean", "surface dist"),
    ("outlier_share", "outliers (3 sigma)"),
    ("far_share", f"far (>{FAR_DISTANCE:g})"),
    ("curved_normal_err", "curved normal err (deg)"),
    ("curved_surface", "curved dist"),
    ("spurious_edge_share", "spurious edge"),
    ("density_rel_iqr", "density IQR / median"),  # the one measure a real scan has
    ("seconds", "s"),
]
#: The summary's measures and which way is better: ours / best CGAL, family by family.
SUMMARY: list[tuple[str, str, Callable[[Iterable[float]], float]]] = [
    (f"f@{T0}", f"edge F@{T0}", max),
    ("nerr_in_out", "sharp-region normal error", min),
    ("dist_mean", "surface distance", min),
    ("outlier_share", "outliers (3 sigma)", min),
    ("far_share", f"far share (>{FAR_DISTANCE:g})", min),
    ("curved_normal_err", "curved-face normal error", min),
    ("curved_surface", "curved-face surface distance", min),
    ("spurious_edge_share", "spurious edge points", min),
]
#: The classical methods "best CGAL" is taken over (whichever of them ran).
CGAL_METHODS = ("ear", "ear-edge", "bilateral", "jet", "wlop")
OURS = "ours"


def group_of(rec: dict[str, Any]) -> str:
    """Family, with ``/denoise`` for the famdn: cases: the two modes are separate families of rows."""
    return rec["family"] + ("/denoise" if rec["mode"] == "denoise" else "")


def group_order(records: list[dict[str, Any]]) -> list[str]:
    known = [f + s for s in ("", "/denoise") for f in family_shapes()]
    present = {group_of(r) for r in records}
    return [g for g in known if g in present] + sorted(present - set(known))


def case_label(rec: dict[str, Any]) -> str:
    """The shape and what was done to its input (so noise and size variants tell apart)."""
    if rec["family"] == "real":
        return f"{rec['shape']} ({rec['points']} pts)"
    return f"{rec['shape']} (σ {rec['noise_percent']:g}%, {rec['outlier_percent']:g}% out, {rec['points']} pts)"


def by_case(records: list[dict[str, Any]], group: str) -> dict[str, dict[str, dict[str, Any]]]:
    """case -> method -> record, for one family, in run order."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for rec in records:
        if group_of(rec) == group:
            out.setdefault(rec["case"], {})[rec["method"]] = rec
    return out


def family_table(records: list[dict[str, Any]], group: str) -> list[str]:
    """Rows: every shape x method (the input first); columns: :data:`COLUMNS`."""
    header = ["shape", "method"] + [h for _, h in COLUMNS]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    notes: list[str] = []
    for case, runs in by_case(records, group).items():
        for meth in method_order(list(runs)):
            row = runs[meth]
            if row["status"] != "ok":
                # "not run on <kind> cases" is the harness's design (EAR on denoise), not news
                if not row.get("reason", "").startswith("not run on"):
                    notes.append(f"- `{meth}` on `{case}`: {row['status']}: {row.get('reason', '')}")
                continue
            cells = [case_label(row), meth] + [fmt(metric(row, key, None)) for key, _ in COLUMNS]
            lines.append("| " + " | ".join(cells) + " |")
    return lines + ([""] + notes if notes else [])


def ratio(ours: float | None, ref: float | None) -> float | None:
    """ours / ref; 1 where both are 0, inf where only the reference is."""
    if ours is None or ref is None or math.isnan(ours) or math.isnan(ref):
        return None
    if ref == 0:
        return 1.0 if ours == 0 else math.inf
    return ours / ref


def family_ratio(
    records: list[dict[str, Any]], group: str, key: str, best: Callable[[Iterable[float]], float]
) -> float | None:
    """Mean over the family's cases of ours / the best CGAL method on that case."""
    ratios = []
    for runs in by_case(records, group).values():
        ours = metric(runs[OURS], key, None) if OURS in runs else None
        found = [metric(runs[mm], key, None) for mm in CGAL_METHODS if mm in runs]
        refs = [v for v in found if v is not None and not math.isnan(v)]
        r = ratio(ours, best(refs) if refs else None)
        if r is not None:
            ratios.append(r)
    return sum(ratios) / len(ratios) if ratios else None


def summary(records: list[dict[str, Any]]) -> list[str]:
    """Per measure, the family where ours compares worst with the best CGAL method."""
    groups = group_order(records)
    lines = [
        "| measure | better | worst family | ours / best CGAL there | every family |",
        "|---|---|---|---|---|",
    ]
    for key, label, best in SUMMARY:
        per = {g: r for g in groups if (r := family_ratio(records, g, key, best)) is not None}
        if not per:
            continue
        worst = (min if best is max else max)(per, key=lambda g: per[g])
        every = ", ".join(f"{g} {fmt(r)}" for g, r in per.items())
        better = "higher" if best is max else "lower"
        lines.append(f"| {label} | {better} | {worst} | {fmt(per[worst])} | {every} |")
    return lines


def markdown(records: list[dict[str, Any]], commands: list[str]) -> str:
    lines = [
        "# Shape-family benchmark",
        "",
        "Made by " + ("; ".join(f"`{c}`" for c in commands) or "(not recorded)") + ".",
        "Distances are fractions of the bounding-box diagonal; definitions in FAMILIES.md.",
        "",
        "## Worst family, ours against the best CGAL method",
        "",
        "Ratio per case, averaged over a family's cases; best CGAL is the best of "
        + ", ".join(CGAL_METHODS)
        + " that ran, per case and measure.",
        "",
        *summary(records),
    ]
    for group in group_order(records):
        lines += ["", f"## {group}", "", *family_table(records, group)]
    return "\n".join(lines) + "\n"
