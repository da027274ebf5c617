"""Scaling benchmark: one part at growing scan sizes, at defaults, stage by stage.

    python -m benchmarks.speed.scaling --sizes 20000,100000,500000 --out bench-out/scaling
    python -m benchmarks.speed.scaling --sizes 2000000 --no-ear --out bench-out/scaling
    python -m benchmarks.speed.scaling --sizes 5000 --budget 5 --out /tmp/scaling   # a smoke run
    python -m benchmarks.speed.scaling --prepare --sizes 2000000 --out bench-out/scaling  # its input, then
    python -m benchmarks.speed.scaling --child engine --sizes 2000000 --out bench-out/scaling  # the engine alone
    python -m benchmarks.speed.scaling --score --sizes 2000000 --out bench-out/scaling  # then its quality

For each size, the same part (``--shape``, a machined flange by default:
bores, bolt holes, circular creases) is sampled with Gaussian noise and
outliers, and consolidated by ``selfsample.pipeline.consolidate`` at
defaults in a child process of its own, so the figures are that run's:

- each step's wall time (reading, outliers, labels, training, synthesis,
  post-filter, orientation, writing) from the engine's progress events;
- the longest silence: the most seconds between two progress events, the
  figure behind "no stage runs for more than 30 s without moving";
- the child's peak resident set (VmHWM; the child reads the scan
  from a .npy file, so the figure is the method's own);
- the quality measures of the shape-families benchmark
  (:mod:`benchmarks.quality.evaluate`): sharp-region normal error and mean
  surface distance, for the raw input, the engine's output and CGAL's EAR
  run on the same scan (its own child, its own time and memory).

Results land in ``<out>/scaling.json`` (one row per size and method, kept
across runs) and ``<out>/SCALING.md`` with a log-log plot of time and peak
memory against the input size (``<out>/scaling.png``); ``--publish`` also
writes the page and plot to ``benchmarks/speed/``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.quality.cases import FamilySpec, make_family

DEFAULT_SIZES = (20_000, 100_000, 500_000)
SHAPE = "flange"
NOISE_PERCENT = 0.125  # of the bounding-box diagonal
OUTLIER_PERCENT = 1.0
#: Measures copied into the table, with their headings.
MEASURES = {"nerr_out": "sharp normal err (deg)", "dist_mean": "surface dist", "far_share": "far share"}


def build(shape: str, points: int) -> Any:
    spec = FamilySpec("fam", shape, NOISE_PERCENT, OUTLIER_PERCENT, points)
    return make_family(spec, Path("."))


def peak_rss_gb() -> float:
    """This process's peak resident set, from /proc (VmHWM): ru_maxrss after
    fork and exec can report the parent's peak instead."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1e6  # kB
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


# ---- children ---------------------------------------------------------------


def run_engine(shape: str, points: int, out: Path, budget: float | None = None) -> dict[str, Any]:
    """Consolidate at defaults; the step times come from the progress events."""
    from selfsample.events import ProgressEvent
    from selfsample.io import PointCloud, write_scan
    from selfsample.params import JobParams
    from selfsample.pipeline import consolidate

    scan = np.load(out / f"input-{points}.npy")
    rss_before = peak_rss_gb()
    marks: list[tuple[float, str]] = []

    def on_event(ev: ProgressEvent) -> None:
        marks.append((time.monotonic(), ev.step.value if ev.step else ev.stage.value))

    start = time.monotonic()
    marks.append((start, "reading"))  # the scan is built in memory: reading is the write below, once
    params = JobParams() if budget is None else JobParams(time_budget=budget)
    result = consolidate(PointCloud(scan, None), params, on_event=on_event)
    path = out / f"engine-{points}.ply"
    t0 = time.monotonic()
    write_scan(path, result.points, result.normals)
    marks.append((t0, "writing"))
    marks.append((time.monotonic(), "end"))
    np.save(out / f"engine-{points}.npy", result.points)
    return {
        "seconds": marks[-1][0] - start,
        "steps": _step_seconds(marks),
        "longest_silence": max(b[0] - a[0] for a, b in zip(marks, marks[1:], strict=False)),
        "longest_silence_step": max(zip(marks, marks[1:], strict=False), key=lambda ab: ab[1][0] - ab[0][0])[0][1],
        "peak_rss_gb": peak_rss_gb(),
        "rss_before_gb": rss_before,
        "points_out": len(result.points),
        "iterations": result.iterations,
        "stop_reason": result.stop_reason.value,
        "patch_size": result.patch_size,
    }


def run_ear(shape: str, points: int, out: Path, budget: float | None = None) -> dict[str, Any]:
    from benchmarks.quality.baselines import ear

    scan = np.load(out / f"input-{points}.npy")
    start = time.monotonic()
    output = ear(scan, 2 * points, outliers=True)  # the families' target: twice the input
    seconds = time.monotonic() - start
    np.save(out / f"ear-{points}.npy", output)
    return {"seconds": seconds, "peak_rss_gb": peak_rss_gb(), "points_out": len(output)}


def _step_seconds(marks: list[tuple[float, str]]) -> dict[str, float]:
    """Seconds per step: each event's step runs until the next event's."""
    steps: dict[str, float] = {}
    for (t, step), (t_next, _) in zip(marks, marks[1:], strict=False):
        steps[step] = steps.get(step, 0.0) + (t_next - t)
    steps.pop("done", None)
    return steps


# ---- the parent ---------------------------------------------------------------


def child(method: str, shape: str, points: int, out: Path, budget: float | None) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "benchmarks.speed.scaling", "--child", method, "--shape", shape]
    cmd += ["--sizes", str(points), "--out", str(out)] + ([] if budget is None else ["--budget", str(budget)])
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if proc.returncode != 0:
        raise SystemExit(f"{method} at {points} points failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def score(case: Any, truth: Any, output: np.ndarray | None) -> dict[str, float]:
    from benchmarks.quality.evaluate import evaluate

    measures = evaluate(case, truth, case.points if output is None else output).measures
    return {k: float(measures[k]) for k in MEASURES if k in measures}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default=",".join(map(str, DEFAULT_SIZES)))
    ap.add_argument("--shape", default=SHAPE)
    ap.add_argument("--out", type=Path, default=Path("bench-out/scaling"))
    ap.add_argument("--budget", type=float, help="training seconds (default: the job default)")
    ap.add_argument("--no-ear", action="store_true", help="skip CGAL's EAR (hours at millions of points)")
    ap.add_argument("--publish", action="store_true", help="also write the page and plot into benchmarks/speed/")
    ap.add_argument("--prepare", action="store_true", help="only build and save each size's input-N.npy in --out")
    ap.add_argument(
        "--score", action="store_true", help="only score the input and the engine-N.npy already in --out, per size"
    )
    ap.add_argument("--child", choices=["engine", "ear"], help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    if args.child:
        run = run_engine if args.child == "engine" else run_ear
        print(json.dumps(run(args.shape, sizes[0], args.out, args.budget)))
        return 0
    if args.prepare:
        for n in sizes:
            np.save(args.out / f"input-{n}.npy", build(args.shape, n).points)
        return 0
    from benchmarks.quality.evaluate import build_truth

    if args.score:
        for n in sizes:
            case = build(args.shape, n)
            truth = build_truth(case)
            output = np.load(args.out / f"engine-{n}.npy")
            quality = {"input": score(case, truth, None), "engine": score(case, truth, output)}
            print(json.dumps({f"{args.shape}:{n}": quality}), flush=True)
        return 0

    table = args.out / "scaling.json"
    rows: dict[str, Any] = json.loads(table.read_text()) if table.exists() else {}
    for n in sizes:
        # The scan is made here and read by the children, so their peak
        # memory is the method's own, not the mesh library's.
        # (built once: at millions of points the case and its truth take minutes)
        case = build(args.shape, n)
        truth = build_truth(case)
        np.save(args.out / f"input-{n}.npy", case.points)
        row: dict[str, Any] = {"input": {"quality": score(case, truth, None)}}
        print(f"{n:,} points: engine ...", flush=True)
        row["engine"] = child("engine", args.shape, n, args.out, args.budget)
        row["engine"]["quality"] = score(case, truth, np.load(args.out / f"engine-{n}.npy"))
        if not args.no_ear:
            print(f"{n:,} points: ear ...", flush=True)
            row["ear"] = child("ear", args.shape, n, args.out, args.budget)
            row["ear"]["quality"] = score(case, truth, np.load(args.out / f"ear-{n}.npy"))
        row["load"] = os.getloadavg()[0]
        rows[f"{args.shape}:{n}"] = row
        table.write_text(json.dumps(rows, indent=1, sort_keys=True))
        print(json.dumps(row, indent=1), flush=True)
    write_report(rows, args.out)
    if args.publish:
        write_report(rows, PUBLISHED)
    return 0


PUBLISHED = Path(__file__).parent  # benchmarks/speed/SCALING.md and scaling.png


def write_report(rows: dict[str, Any], out: Path) -> None:
    from benchmarks.speed.scaling_report import markdown, plot

    (out / "SCALING.md").write_text(markdown(rows))
    plot(rows, out / "scaling.png")


if __name__ == "__main__":
    raise SystemExit(main())
