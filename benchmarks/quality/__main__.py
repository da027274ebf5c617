"""``python -m benchmarks.quality``: build the cases, run the methods, write the report.

Quick tuning run:   python -m benchmarks.quality --out bench-out/tune --cases sharp --methods ours,ear --budget 60
Full report:        python -m benchmarks.quality --out bench-out/quality --publish
Tables only again:  python -m benchmarks.quality --report-only --publish
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from .cases import CASE_NAMES, CASE_POINTS, data_dir
from .methods import METHODS, RunSettings
from .report import KIND_ORDER, kind_table, write_report
from .runner import load_results, log, run_all

PUBLISH_DIR = Path(__file__).resolve().parent


def _names(value: str, known: tuple[str, ...] | list[str], what: str, parser: argparse.ArgumentParser) -> list[str]:
    names = [v.strip() for v in value.split(",") if v.strip()]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        parser.error(f"unknown {what} {', '.join(unknown) or '(none given)'}; choose from {', '.join(known)}")
    return names


def _param(text: str) -> tuple[str, object]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.quality", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", type=Path, default=Path("bench-out/quality"), help="results, outputs, cases, report")
    p.add_argument("--budget", type=float, default=120.0, help="engine training seconds per case (default 120)")
    p.add_argument("--cases", default=",".join(CASE_NAMES), help=f"comma list of {', '.join(CASE_NAMES)}")
    p.add_argument("--methods", default=",".join(METHODS), help=f"comma list of {', '.join(METHODS)}")
    p.add_argument("--data", type=Path, default=None, help="shared data folder (default ../shared/data)")
    p.add_argument("--points", type=int, default=CASE_POINTS, help="points per synthetic case (default 20000)")
    p.add_argument("--real-max-points", type=int, default=CASE_POINTS, help="thin real scans to this many points")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra JobParams field for the engine runs, e.g. --param lr=1e-3 (repeatable)",
    )
    p.add_argument("--fresh", action="store_true", help="forget earlier rows in <out>/results.json")
    p.add_argument("--report-only", action="store_true", help="rebuild the report from saved results")
    p.add_argument("--publish", action="store_true", help="also write benchmarks/quality/REPORT.md and figures/")
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    cases = _names(args.cases, CASE_NAMES, "case", p)
    methods = _names(args.methods, list(METHODS), "method", p)
    if args.budget <= 0:
        p.error("--budget must be positive")
    if args.points < 500 or args.real_max_points < 500:
        p.error("--points and --real-max-points must be at least 500")
    out: Path = args.out
    if args.fresh and (out / "results.json").exists():
        (out / "results.json").unlink()
    start = time.perf_counter()
    command = "python -m benchmarks.quality " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    if args.report_only:
        results = load_results(out)
        if not results["runs"]:
            p.error(f"no results in {out}/results.json to report on; run without --report-only first")
    else:
        settings = RunSettings(budget=args.budget, seed=args.seed, device=args.device, overrides=dict(args.param))
        results = run_all(
            out, cases, methods, settings, data_dir(args.data), args.real_max_points, args.points, command
        )
    path = write_report(results, out, command, PUBLISH_DIR if args.publish else None)
    for kind in KIND_ORDER:
        table = kind_table({**results, "cases": {c: r for c, r in results["cases"].items() if c in cases}}, kind)
        if table:
            print(f"\n## {kind}\n" + "\n".join(table))
    log(
        f"report {path} ({time.perf_counter() - start:.0f}s)"
        + (f", published to {PUBLISH_DIR}/REPORT.md" if args.publish else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
