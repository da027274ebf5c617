"""Run methods on cases and keep what they produced.

Results accumulate in ``<out>/results.json`` keyed by case and method, so a
quick tuning run (one case, one method) updates its rows without discarding
the rest; every row records when and with which budget it was made. Output
clouds go to ``<out>/outputs/<case>/<method>.npy`` so the report and its
figures can be rebuilt without rerunning anything.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
import traceback
from collections.abc import Iterable
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from . import cases as cases_mod
from .evaluate import build_truth, evaluate
from .methods import METHODS, RunSettings


def log(msg: str) -> None:
    print(f"[quality {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load_results(out: Path) -> dict[str, Any]:
    path = out / "results.json"
    if path.is_file():
        return json.loads(path.read_text())
    return {"cases": {}, "runs": {}, "skipped_cases": {}}


def save_results(out: Path, results: dict[str, Any]) -> Path:
    path = out / "results.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=1, sort_keys=True))
    tmp.replace(path)
    return path


def environment() -> dict[str, Any]:
    """Versions and machine, recorded with every row."""
    env: dict[str, Any] = {"python": platform.python_version(), "machine": platform.platform(), "cpus": os.cpu_count()}
    for mod in ("numpy", "scipy", "trimesh", "torch"):
        try:
            env[mod] = __import__(mod).__version__
        except ImportError:
            env[mod] = None
    try:
        from importlib.metadata import version

        env["cgal"] = version("cgal")
    except Exception:
        env["cgal"] = None
    return env


def outputs_dir(out: Path, case: str) -> Path:
    return out / "outputs" / case


def run_all(
    out: Path,
    case_names: Iterable[str],
    method_names: Iterable[str],
    settings: RunSettings,
    data: Path,
    real_max_points: int,
    points: int = cases_mod.CASE_POINTS,
    command: str = "",
) -> dict[str, Any]:
    """Build each case, run each applicable method, measure, save after every row."""
    out.mkdir(parents=True, exist_ok=True)
    results = load_results(out)
    if command and command not in results.setdefault("commands", []):
        results["commands"].append(command)
    env = environment()
    method_names = list(method_names)
    for name in case_names:
        try:
            case = cases_mod.build_case(name, data, real_max_points=real_max_points, points=points)
        except cases_mod.DataMissing as exc:
            log(f"skip case {name}: {exc}")
            results["skipped_cases"][name] = str(exc)
            save_results(out, results)
            continue
        results["skipped_cases"].pop(name, None)
        cases_mod.write_case(case, out / "cases")
        record = case_record(case)
        if results["cases"].get(name, record) != record and results["runs"].pop(name, None):
            log(f"case {name} differs from the one in {out}/results.json (size or seed): its earlier rows are dropped")
        results["cases"][name] = record
        log(f"case {name}: {case.description}")
        truth = build_truth(case)
        for mname in method_names:
            row = run_one(case, truth, mname, settings, out)
            row.update(when=datetime.now(UTC).isoformat(timespec="seconds"), env=env, settings=asdict(settings))
            results["runs"].setdefault(name, {})[mname] = row
            save_results(out, results)
    return results


def case_record(case: cases_mod.Case) -> dict[str, Any]:
    return {
        "kind": case.kind,
        "mode": case.mode,
        "n": case.n,
        "target_points": case.target_points,
        "noise_sigma": case.noise_sigma,
        "has_outliers": case.has_outliers,
        "description": case.description,
        "seed": case.seed,
    }


def run_one(case: cases_mod.Case, truth, mname: str, settings: RunSettings, out: Path) -> dict[str, Any]:
    """One row: ok with metrics, skipped with a reason, or failed with the error."""
    method = METHODS[mname]
    reason = method.skip_reason(case)
    if reason:
        log(f"  {mname}: skipped ({reason})")
        return {"status": "skipped", "reason": reason}
    log(f"  {mname}: running")
    try:
        result = method.run(case, settings)
    except Exception as exc:  # a failing method is a row of the report, not the end of it
        log(f"  {mname}: FAILED {exc!r}")
        return {
            "status": "failed",
            "reason": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=5),
        }
    folder = outputs_dir(out, case.name)
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / f"{mname}.npy", result.points.astype(np.float32))
    t0 = time.perf_counter()
    ev = evaluate(case, truth, result.points, seed=settings.seed)
    if ev.surface_dist is not None:
        np.save(folder / f"{mname}.dist.npy", ev.surface_dist.astype(np.float32))
    log(
        f"  {mname}: {len(result.points)} points in {result.seconds:.1f}s (measured in {time.perf_counter() - t0:.1f}s)"
    )
    return {"status": "ok", "seconds": result.seconds, "metrics": ev.measures, "info": result.info}
