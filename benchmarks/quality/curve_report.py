"""The learning curves' report: CURVES.md tables (when each criterion's baseline is
crossed) and the curve figures, from ``curves.json`` alone (see curve.py)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

BASELINES = ("wlop", "ear", "ear-edge", "bilateral", "jet")


@dataclass(frozen=True)
class Criterion:
    """One measure of a case, the baselines it must beat, and which way is better."""

    key: str
    title: str
    references: tuple[str, ...]
    higher_is_better: bool
    fixed: float | None = None  # a target instead of a baseline (sparse: 2.5x)


CRITERIA: dict[str, tuple[Criterion, ...]] = {
    "sharp": (
        Criterion("f@0.005", "edge F@0.005", ("ear", "ear-edge"), True),
        Criterion("nerr_in_out", "sharp-region normal error in+out (deg)", ("ear", "ear-edge"), False),
        Criterion("dist_mean", "mean distance to the surface", BASELINES, False),
        Criterion("outlier_share", "share of points off the surface", BASELINES, False),
    ),
    "sparse": (
        Criterion("ratio", "input density IQR / IQR", (), True, fixed=2.5),
        Criterion("coverage_p95", "coverage p95 (holes)", ("input",), False),
        Criterion("dist_mean", "mean distance to the surface", BASELINES, False),
    ),
    "denoise": (Criterion("dist_mean", "mean distance to the surface", ("bilateral", "jet", "wlop"), False),),
}


def crossing(series: list[dict[str, Any]], crit: Criterion, reference: float | None, which: str) -> str:
    """The first snapshot time where ``which`` beats ``reference``, or 'not by T s'."""
    if reference is None:
        return "-"
    for row in series:
        v = row["series"].get(which, {}).get(crit.key)
        if v is not None and ((v > reference) if crit.higher_is_better else (v < reference)):
            return f"{row['t']:.0f} s"
    return f"not by {series[-1]['t']:.0f} s" if series else "-"


def reference_value(crit: Criterion, base: dict[str, dict[str, float]]) -> tuple[float | None, str]:
    if crit.fixed is not None:
        return crit.fixed, f"target {crit.fixed:g}"
    vals = [(base[r][crit.key], r) for r in crit.references if r in base and crit.key in base[r]]
    if not vals:
        return None, "-"
    v, name = (max if crit.higher_is_better else min)(vals)
    return v, name


def own_series(row: dict[str, Any]) -> str:
    """The name of the series that is the variant's own output (what ``default`` points at)."""
    return next(k for k, v in row["series"].items() if k != "default" and v == row["series"]["default"])


def markdown(data: dict[str, Any], fig_prefix: str) -> str:
    lines = [
        "Made by " + "; ".join(f"`{c}`" for c in data.get("commands", [])) + ".",
        "",
        "Each curve is one training run at its budget; the clock stops while a snapshot is scored. "
        "Every snapshot is scored with no post-filter (`none`) and with K bilateral passes "
        "(`bilateralK`); `*` marks the variant's own output. Values are listed at each snapshot "
        "time (value@seconds). The crossing is the first snapshot that beats the reference.",
        "",
    ]
    for case_name, base in data["baselines"].items():
        kind = data["cases"][case_name]["kind"]
        crits = CRITERIA[kind]
        lines += [
            f"### `{case_name}` ({data['cases'][case_name]['description']})",
            "",
            f"![curve-{case_name}]({fig_prefix}curve-{case_name}.png)",
            "",
            "References (best classical method): "
            + "; ".join(f"{c.key}: {reference_value(c, base)[1]} {fmt(reference_value(c, base)[0])}" for c in crits),
            "",
            "| variant | series | " + " | ".join(c.key for c in crits) + " | crossing |",
            "|" + "---|" * (len(crits) + 3),
        ]
        for variant, runs in data["runs"].items():
            series = runs.get(case_name, {}).get("points")
            if not series:
                continue
            own = own_series(series[-1])
            for which in sorted(k for k in series[-1]["series"] if k != "default"):
                cells = [
                    ", ".join(f"{fmt(r['series'].get(which, {}).get(c.key))}@{r['t']:.0f}" for r in series)
                    for c in crits
                ]
                cross = "; ".join(f"{c.key}: {crossing(series, c, reference_value(c, base)[0], which)}" for c in crits)
                lines.append(
                    f"| {variant} | {which}{' *' if which == own else ''} | " + " | ".join(cells) + f" | {cross} |"
                )
        lines += [
            "",
            "| variant | overrides | budget s | iterations | stop | load at start |",
            "|---|---|---|---|---|---|",
        ]
        for v, r in ((v, r[case_name]) for v, r in data["runs"].items() if case_name in r):
            last = r["points"][-1]
            lines.append(
                f"| {v} | {r['overrides'] or '-'} | {fmt(r['budget'])} | {last['iteration']} | "
                f"{last.get('stop_reason', '-')} | {r.get('load', '-')} |"
            )
        lines.append("")
    return "\n".join(lines) + "\n"


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def figures(data: dict[str, Any], folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    for case_name, base in data["baselines"].items():
        crits = CRITERIA[data["cases"][case_name]["kind"]]
        fig, axes = plt.subplots(1, len(crits), figsize=(4.2 * len(crits), 3.4), squeeze=False)
        for ax, c in zip(axes[0], crits, strict=True):
            variants = [v for v, runs in data["runs"].items() if runs.get(case_name, {}).get("points")]
            for variant in variants:
                series = data["runs"][variant][case_name]["points"]
                own = own_series(series[-1])
                shown = sorted(k for k in series[-1]["series"] if k != "default") if variant == variants[-1] else [own]
                for which in shown:
                    ts = [r["t"] for r in series]
                    vs = [r["series"].get(which, {}).get(c.key, np.nan) for r in series]
                    ax.plot(
                        ts,
                        vs,
                        marker="o",
                        lw=2.0 if which == own else 1.0,
                        ls="-" if which == own else ":",
                        label=f"{variant} {which}" + (" *" if which == own else ""),
                    )
            ref, name = reference_value(c, base)
            if ref is not None:
                ax.axhline(ref, color="k", ls="--", lw=1, label=f"best classical: {name}")
            if "input" in base and c.key in base["input"]:
                ax.axhline(base["input"][c.key], color="grey", ls=":", lw=1, label="input")
            ax.set_xlabel("training wall time (s)")
            ax.set_title(c.title, fontsize=9)
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=6, loc="best")
        fig.suptitle(f"{case_name}: quality against training time (* = the variant's own output)", fontsize=10)
        fig.tight_layout()
        fig.savefig(folder / f"curve-{case_name}.png", dpi=110)
        plt.close(fig)
