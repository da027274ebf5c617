"""Learning curves: quality against wall time of training, beside the classical baselines.

    python -m benchmarks.quality.curve --variant current                      # sharp, sparse, denoise-1.0 to 300 s
    python -m benchmarks.quality.curve --variant old --param lr_schedule=constant --param remove_outliers=false
    python -m benchmarks.quality.curve --report-only --publish               # CURVES.md + figures/curve-*.png

For each case, the engine trains once with the given budget; as training
time passes each mark (30, 60, 150, 300, ... s up to the budget) the
weight average is snapshotted, synthesised and scored, and the clock is
paused while that happens (:meth:`selfsample.train.Trainer.run`'s marks).
The last point is the model the pipeline would return at that budget.
Every snapshot is scored as the pipeline's own output (the variant's
post-filter) and, with ``--post-passes``, also with 0..k bilateral passes,
so one training run tells how much the post-filter adds.

Note on schedules: with the default cosine learning rate a snapshot at
60 s of a 300 s run is not what a 60 s budget would give (the rate has not
decayed yet); only the last point of a curve is a finished run. Curves to
compare variants therefore share one budget.

Results accumulate in ``<out>/curves.json`` keyed by variant and case, and
the classical baselines (CGAL, seconds each) are computed once per case.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import shlex
import sys
import time
from datetime import UTC
from pathlib import Path
from typing import Any

import numpy as np

from . import cases as cases_mod
from .__main__ import _param
from .curve_report import BASELINES, CRITERIA, figures, markdown
from .evaluate import build_truth, evaluate
from .methods import METHODS, RunSettings
from .runner import environment, log

PUBLISH_DIR = Path(__file__).resolve().parent
DEFAULT_CASES = ("sharp", "sparse", "denoise-1.0")
MARKS = (30.0, 60.0, 150.0, 300.0, 600.0, 1200.0)


def scores(case: cases_mod.Case, truth, points: np.ndarray, input_iqr: float | None) -> dict[str, float]:
    m = evaluate(case, truth, points, seed=0).measures
    if input_iqr is not None and m.get("density_iqr"):
        m["ratio"] = input_iqr / m["density_iqr"]
    return m


def baseline_scores(case: cases_mod.Case, truth, cache: dict[str, Any]) -> dict[str, dict[str, float]]:
    """The input's and each classical method's measures (cached per case)."""
    if case.name in cache:
        return cache[case.name]
    rows: dict[str, dict[str, float]] = {}
    input_iqr = None
    for name in ("input", *BASELINES):
        method = METHODS[name]
        if method.skip_reason(case):
            continue
        out = method.run(case, RunSettings())
        rows[name] = scores(case, truth, out.points, input_iqr)
        rows[name]["seconds"] = out.seconds
        if name == "input":
            input_iqr = rows[name]["density_iqr"]
            rows[name]["ratio"] = 1.0
        log(f"  baseline {name}: {out.seconds:.1f}s")
    cache[case.name] = rows
    return rows


def run_curve(
    case: cases_mod.Case,
    truth,
    overrides: dict[str, Any],
    budget: float,
    marks: list[float],
    post_passes: list[str],
    input_iqr: float,
    device: str,
) -> list[dict[str, Any]]:
    """Train once on ``case`` and score a snapshot at every mark and at the end."""
    from selfsample.io import PointCloud
    from selfsample.params import JobParams
    from selfsample.pipeline import make_trainer, post_filter_output, prepare, synthesise_output

    params = JobParams(
        **{"mode": case.mode, "time_budget": budget, "points": case.target_points, "device": device, **overrides}
    )
    t0 = time.perf_counter()
    prep = prepare(PointCloud(points=case.points.copy(), normals=None), params)
    prep_seconds = time.perf_counter() - t0
    trainer = make_trainer(prep)
    raw_prep = dataclasses.replace(prep, params=prep.params.model_copy(update={"post_filter": "none"}))
    scan = prep.frame.from_unit(prep.unit)  # the post-filter's scan tests, in the frame ``raw`` comes in
    own = prep.params.post_filter, prep.params.post_filter_passes
    points: list[dict[str, Any]] = []
    final: dict[str, Any] = {}

    def snapshot(tr, elapsed: float) -> None:
        t = time.perf_counter()
        model = tr.ema.module
        raw, _ = synthesise_output(raw_prep, model, case.target_points, autocast=tr.use_autocast)
        final["synth_seconds"] = time.perf_counter() - t
        row: dict[str, Any] = {"t": elapsed, "iteration": tr.iteration, "series": {}}
        t_post = time.perf_counter()
        final["points"] = post_filter_output(raw, prep.params, scan)[0]  # the pipeline's own output, and its cost
        final["synth_seconds"] += time.perf_counter() - t_post
        own_name = "none" if own[0] == "none" else f"{own[0]}{own[1]}"
        row["series"][own_name] = scores(case, truth, final["points"], input_iqr)
        for token in post_passes:
            name, pts_of = _post_series(token, raw, prep.params, scan)
            if name not in row["series"]:
                row["series"][name] = scores(case, truth, pts_of(), input_iqr)
        row["series"]["default"] = row["series"][own_name]
        points.append(row)
        main = row["series"]["default"]
        log(
            f"  t={elapsed:.0f}s it={tr.iteration} "
            + " ".join(f"{c.key}={main.get(c.key, float('nan')):.4g}" for c in CRITERIA[case.kind])
            + f" (scored in {time.perf_counter() - t:.0f}s)"
        )

    outcome = trainer.run(marks=[m for m in marks if m < budget], on_mark=snapshot)
    snapshot(trainer, outcome.seconds)
    points[-1]["stop_reason"] = outcome.stop_reason.value
    points[-1]["prepare_seconds"] = prep_seconds
    info = {
        "mode": case.mode,
        "stop_reason": outcome.stop_reason.value,
        "iterations": int(outcome.iterations),
        "train_seconds": float(outcome.seconds),
        "device": str(prep.device),
        "overrides": overrides,
        "subset_size": int(prep.subset_size),
        "balanced": bool(prep.balanced),
        "seconds": prep_seconds + float(outcome.seconds) + final["synth_seconds"],
    }
    return points, final["points"], info


def _post_series(token: str, raw: np.ndarray, params, scan: np.ndarray) -> tuple[str, Any]:
    """A ``--post-passes`` token -> (series name, points maker): a count k is k
    bilateral passes over the whole cloud, a name is that ``post_filter``
    with the job's pass count (to pair another filter with the variant's own),
    given the ``scan`` as the pipeline gives it."""
    from typing import get_args

    from selfsample.params import PostFilter
    from selfsample.pipeline import post_filter_output
    from selfsample.postfilter import bilateral_filter

    if token.isdigit():
        k = int(token)
        return ("none" if k == 0 else f"bilateral{k}"), (lambda: raw if k == 0 else bilateral_filter(raw, k)[0])
    if token not in get_args(PostFilter):
        raise SystemExit(f"--post-passes: {token!r} is neither a pass count nor one of {get_args(PostFilter)}")
    other = params.model_copy(update={"post_filter": token})
    return f"{token}{other.post_filter_passes}", (lambda: post_filter_output(raw, other, scan)[0])


def record_row(
    quality_out: Path,
    case: cases_mod.Case,
    truth,
    output: np.ndarray,
    info: dict[str, Any],
    budget: float,
    wall: float,
    command: str = "",
) -> None:
    """Store the last snapshot as the ``ours`` row of a ``python -m benchmarks.quality`` results file,
    so the report's tables use this very run instead of training again."""
    from dataclasses import asdict
    from datetime import datetime

    from .runner import case_record, load_results, outputs_dir, save_results

    quality_out.mkdir(parents=True, exist_ok=True)
    results = load_results(quality_out)
    if command and command not in results.setdefault("commands", []):
        results["commands"].append(command)
    results["cases"][case.name] = case_record(case)
    folder = outputs_dir(quality_out, case.name)
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / "ours.npy", output.astype(np.float32))
    ev = evaluate(case, truth, output, seed=0)
    if ev.surface_dist is not None:
        np.save(folder / "ours.dist.npy", ev.surface_dist.astype(np.float32))
    results["runs"].setdefault(case.name, {})["ours"] = {
        "status": "ok",
        "seconds": wall,
        "metrics": ev.measures,
        "info": info,
        "when": datetime.now(UTC).isoformat(timespec="seconds"),
        "env": environment(),
        "settings": asdict(RunSettings(budget=budget, overrides=info["overrides"])),
    }
    save_results(quality_out, results)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.quality.curve",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--variant", default="current", help="name of this engine variant in the results")
    p.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="JobParams field for this variant, e.g. --param lr_schedule=constant (repeatable)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="MODULE.NAME=JSON",
        help="set an engine constant for this variant, e.g. --set selfsample.pipeline.CPU_BF16=true",
    )
    p.add_argument("--cases", default=",".join(DEFAULT_CASES))
    p.add_argument("--budget", type=float, default=300.0, help="training seconds (default 300, the job default)")
    p.add_argument("--marks", default=",".join(f"{m:g}" for m in MARKS), help="snapshot times (s) below the budget")
    p.add_argument(
        "--post-passes",
        default="0,1,2",
        help="scored at every snapshot besides the variant's own output: bilateral pass counts, "
        "or post_filter names (e.g. bilateral_flat)",
    )
    p.add_argument("--out", type=Path, default=Path("bench-out/curves"))
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="QUALITY_OUT",
        help="also store each case's last snapshot as the 'ours' row of that quality results folder",
    )
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--publish", action="store_true", help="write benchmarks/quality/CURVES.md and figures/curve-*.png")
    args = p.parse_args(argv)
    engine_constants = dict(_param(text) for text in args.set)
    for dotted, value in engine_constants.items():
        module, _, name = dotted.rpartition(".")
        mod = importlib.import_module(module)
        if not hasattr(mod, name):
            p.error(f"{module} has no {name}")
        setattr(mod, name, value)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "curves.json"
    data = (
        json.loads(path.read_text()) if path.is_file() else {"runs": {}, "baselines": {}, "cases": {}, "commands": []}
    )
    command = "python -m benchmarks.quality.curve " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:])
    )
    if not args.report_only:
        if command not in data["commands"]:
            data["commands"].append(command)
        marks = [float(m) for m in args.marks.split(",") if m.strip()]
        post = [k.strip() for k in args.post_passes.split(",") if k.strip()]
        for name in [c.strip() for c in args.cases.split(",") if c.strip()]:
            case = cases_mod.build_case(name, cases_mod.data_dir())
            truth = build_truth(case)
            # Keyed by the canonical name, as the baselines are.
            data["cases"][case.name] = {"kind": case.kind, "description": case.description}
            log(f"case {case.name}: {case.description}")
            base = baseline_scores(case, truth, data["baselines"])
            load = f"{os.getloadavg()[0]:.2f}"
            series, output, info = run_curve(
                case, truth, dict(args.param), args.budget, marks, post, base["input"]["density_iqr"], args.device
            )
            data["runs"].setdefault(args.variant, {})[case.name] = {
                "overrides": {**dict(args.param), **engine_constants},
                "budget": args.budget,
                "points": series,
                "load": load,
                "env": environment(),
                "when": time.strftime("%Y-%m-%dT%H:%M:%S"),
            }
            path.write_text(json.dumps(data, indent=1))
            if args.record is not None:
                record_row(args.record, case, truth, output, info, args.budget, info["seconds"], command)
    figures(data, args.out / "figures")
    md = markdown(data, "figures/")
    (args.out / "CURVES.md").write_text(md)
    if args.publish:
        figures(data, PUBLISH_DIR / "figures")
        (PUBLISH_DIR / "CURVES.md").write_text(md)
    log(f"curves: {args.out / 'CURVES.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
