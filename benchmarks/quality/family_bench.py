"""``python -m benchmarks.quality.families``: the shape-family benchmark.

Every chosen shape is sampled at every --noise x --outliers x --points
setting (cases ``fam:<shape>:<noise%>:<outlier%>:<points>``, ``famdn:`` with
--modes denoise), each method runs on it through the main harness
(:func:`benchmarks.quality.runner.run_all`, outputs kept beside --out), and
--out gets one record per case x method with every measure and its wall time.

Smoke run:   python -m benchmarks.quality.families --shapes torus,flange --points 3000 --time-budget 10
Full run:    python -m benchmarks.quality.families --shapes all --out bench-out/families/families.json
Tuning:      python -m benchmarks.quality.families --shapes machined --variant post_filter=bilateral --out b/pf.json
Report only: python -m benchmarks.quality.families --report --out bench-out/families/families.json
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

from .__main__ import _param
from .cases import CASE_POINTS, FamilySpec, data_dir
from .families import family_of, family_shapes, has_creases
from .family_report import markdown
from .methods import METHODS, RunSettings
from .runner import log, run_all

#: The engine's name on the command line; the harness calls it "ours".
ALIASES = {"engine": "ours"}
DEFAULT_METHODS = "engine,ear,bilateral,jet"


def shape_names(value: str) -> list[str]:
    """Shapes from a comma list of shape names, family names or 'all', in family order."""
    fams = family_shapes()
    every = [s for shapes in fams.values() for s in shapes]
    picked: set[str] = set()
    for item in (v.strip() for v in value.split(",") if v.strip()):
        if item == "all":
            picked |= set(every)
        elif item in fams:
            picked |= set(fams[item])
        elif item in every:
            picked.add(item)
        else:
            raise ValueError(
                f"unknown shape or family {item!r}; families: {', '.join(fams)}; shapes: {', '.join(every)}"
            )
    if not picked:
        raise ValueError("no shape given")
    return [s for s in every if s in picked]


def method_names(value: str) -> list[str]:
    """The harness's method names, the input's row first (the report compares with it)."""
    names = [ALIASES.get(v.strip(), v.strip()) for v in value.split(",") if v.strip()]
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise ValueError(f"unknown method {', '.join(unknown)}; choose from engine, {', '.join(METHODS)}")
    return ["input"] + [n for n in dict.fromkeys(names) if n != "input"]


def case_names(
    shapes: list[str], modes: list[str], noise: list[float], outliers: list[float], points: list[int]
) -> list[str]:
    """Every case of the grid; a real scan once per mode and size (no noise is added to it)."""
    prefix = {"sharp": "fam", "denoise": "famdn"}
    names = [
        FamilySpec(prefix[mode], shape, nz, out, n).name
        for mode in modes
        for shape in shapes
        for nz in noise
        for out in outliers
        for n in points
    ]
    return list(dict.fromkeys(names))


def records(results: dict[str, Any]) -> list[dict[str, Any]]:
    """One record per family case x method: the case's settings, the row's status, wall time and measures."""
    out = []
    for case, runs in results["runs"].items():
        if case.split(":", 1)[0] not in ("fam", "famdn"):
            continue
        spec = FamilySpec.parse(case)
        head = {
            "case": case,
            "family": family_of(spec.shape),
            "shape": spec.shape,
            "mode": spec.mode,
            "noise_percent": spec.noise_percent,
            "outlier_percent": spec.outlier_percent,
            "points": spec.points,
            "creases": None if spec.real else has_creases(spec.shape),
        }
        out += [{**head, "method": meth, **row} for meth, row in runs.items()]
    return out


def floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.quality.families",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--shapes", default="all", help="comma list of shapes, families or 'all' (default)")
    p.add_argument("--methods", default=DEFAULT_METHODS, help=f"comma list (default {DEFAULT_METHODS})")
    p.add_argument("--modes", default="sharp", help="sharp (fam: cases), denoise (famdn:), or both: sharp,denoise")
    p.add_argument("--time-budget", type=float, default=300.0, help="engine seconds per case (default 300)")
    p.add_argument(
        "--variant", type=_param, action="append", default=[], metavar="KEY=VALUE", help="JobParams override"
    )
    p.add_argument("--noise", type=floats, default=[0.25], help="Gaussian sigma, %% of the diagonal (comma list)")
    p.add_argument("--outliers", type=floats, default=[1.0], help="%% of the points replaced by outliers (list)")
    p.add_argument("--points", type=lambda t: [int(v) for v in floats(t)], default=[CASE_POINTS], help="list")
    p.add_argument("--out", type=Path, default=Path("bench-out/families/families.json"), help="the records")
    p.add_argument("--data", type=Path, default=None, help="shared data folder (default ../shared/data)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--fresh", action="store_true", help="forget the earlier rows kept beside --out")
    p.add_argument("--report", action="store_true", help="only render <out>.md from the records in --out")
    return p


def runs_dir(out: Path) -> Path:
    """Where the harness keeps its results.json, outputs and cases for --out."""
    return out.with_name(out.stem + "-runs")


def write_records(out: Path, results: dict[str, Any]) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"commands": results.get("commands", []), "records": records(results)}
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=1, sort_keys=True))
    tmp.replace(out)


def plan(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """The case and method names the options ask for; ValueError says what is wrong with them."""
    shapes, methods = shape_names(args.shapes), method_names(args.methods)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(mode not in ("sharp", "denoise") for mode in modes):
        raise ValueError(f"--modes takes sharp and/or denoise, not {args.modes!r}")
    if args.time_budget <= 0 or min(args.points) < 500:
        raise ValueError("--time-budget must be positive and --points at least 500")
    return case_names(shapes, modes, args.noise, args.outliers, args.points), methods


def run(args: argparse.Namespace, names: list[str], methods: list[str], command: str) -> None:
    """Run the grid through the harness, then write the records (a re-run updates its rows only)."""
    work = runs_dir(args.out)
    if args.fresh and (work / "results.json").exists():
        (work / "results.json").unlink()
    settings = RunSettings(budget=args.time_budget, seed=args.seed, device=args.device, overrides=dict(args.variant))
    results = run_all(work, names, methods, settings, data_dir(args.data), CASE_POINTS, command=command)
    write_records(args.out, results)


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    command = "python -m benchmarks.quality.families " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    if not args.report:
        try:
            names, methods = plan(args)
        except ValueError as exc:
            p.error(str(exc))
        run(args, names, methods, command)
    elif not args.out.is_file():
        p.error(f"no records at {args.out}; run without --report first")
    payload = json.loads(args.out.read_text())
    text = markdown(payload["records"], payload.get("commands", []))
    args.out.with_suffix(".md").write_text(text)
    print(text)
    log(f"records {args.out}, report {args.out.with_suffix('.md')} (outputs in {runs_dir(args.out)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
