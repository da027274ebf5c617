"""Speed benchmark: training iterations per second and peak memory per subset size,
and the wall time to stop on ../shared/data/anchor.xyz.

    python -m benchmarks.speed.training                       # CPU (and CUDA when present)
    python -m benchmarks.speed.training --sizes 2048,4096 --iterations 20
    python -m benchmarks.speed.training --anchor --budget 300  # time to stop on anchor.xyz

Two engines run side by side in the same invocation: ``before`` is the
engine as it was before issue 10, its own code (commit ``BEFORE_COMMIT``,
unpacked with ``git archive`` into a temporary folder that the child
imports ``selfsample`` from: fp32, three MLP layers per neighbour pair,
squared Chamfer, and that commit's neighbour search and gathers);
``after`` is what ``selfsample.pipeline`` configures today for sharp
mode, its loss included. Targets are 4x the source, as the pipeline's
default. ``before`` needs git and this repository's history; without
them only ``after`` runs.

A shared virtual machine drifts by 10-20% over minutes, so ``--rounds``
runs the engines' children in turn that many times and prints each
engine's median: the two medians come from interleaved runs.

Each (device, size) runs in its own subprocess so its peak memory is its
own: the resident set (ru_maxrss) on CPU, torch's allocator peak on CUDA.
The figures print as one table, side by side, for one machine at a time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ANCHOR = REPO.parent / "shared" / "data" / "anchor.xyz"


# The last commit before issue 10 changed the engine (2026-12-14).
BEFORE_COMMIT = "97c89a5"


def engine_settings(engine: str, device: str) -> dict:
    """TrainConfig fields of today's engine that the pre-issue one lacked (its
    defaults were its settings: fp32 on CPU, three pair layers, squared loss)."""
    import torch

    from selfsample import pipeline

    if engine == "before":
        return {}
    cfg = pipeline.train_config(pipeline.JobParams(mode="sharp").resolved(), 64, device=torch.device(device))
    return {"autocast": cfg.autocast, "spec": cfg.spec, "loss": cfg.loss, "lr_schedule": "constant"}


def unpack_before(into: Path) -> Path | None:
    """The pre-issue engine's ``selfsample`` package under ``into``, or None without git history."""
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", BEFORE_COMMIT, "selfsample"], capture_output=True, check=False
    )
    if archive.returncode != 0:
        return None
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into


def measure(device: str, size: int, iterations: int, batch: int, threads: int | None, engine: str = "after") -> dict:
    """Runs in the child: time ``iterations`` steps after two warm-up steps."""
    import numpy as np
    import torch

    from selfsample.train import TrainConfig, Trainer

    if threads:
        torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    n = 5 * size + 16
    pts = rng.normal(size=(n, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)  # a unit sphere
    labels = rng.random(n) < 0.3
    cfg = TrainConfig(
        subset_size=size,
        batch_size=batch,
        lr=1e-3,
        max_iterations=10**9,
        min_iterations=0,
        time_budget=1e9,
        eval_interval=10**9,
        patience=10,
        p_target=0.85,
        p_source=0.2,
        seed=0,
        target_size=4 * size,
        **engine_settings(engine, device),
    )
    trainer = Trainer(pts, labels, cfg, torch.device(device))
    for _ in range(2):
        trainer.step()
    if device == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    for _ in range(iterations):
        trainer.step()
    if device == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - start
    peak = (
        torch.cuda.max_memory_allocated()
        if device == "cuda"
        else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    )
    return {
        "engine": engine,
        "device": device,
        "subset": size,
        "batch": batch,
        "it_per_s": iterations / seconds,
        "point_it_per_s": batch * size * iterations / seconds,
        "ms_per_it": 1000 * seconds / iterations,
        "peak_mib": peak / 2**20,
        "threads": torch.get_num_threads(),
    }


def run_child(
    device: str, size: int, iterations: int, batch: int, threads: int | None, engine: str, before: Path | None
) -> dict:
    """One engine's figures from a fresh process. ``before``'s runs in the
    unpacked pre-issue package's folder, so ``import selfsample`` finds that
    package first and ``benchmarks`` is found through PYTHONPATH."""
    cmd = [
        sys.executable,
        "-m",
        "benchmarks.speed.training",
        "--child",
        device,
        str(size),
        "--iterations",
        str(iterations),
        "--batch",
        str(batch),
        "--engine",
        engine,
    ]
    if threads:
        cmd += ["--threads", str(threads)]
    cwd, env = REPO, None
    if engine == "before":
        if before is None:
            raise ValueError("the before engine needs its unpacked package")
        cwd, env = before, {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def median_run(runs: list[dict]) -> dict:
    """The run of median speed, with the largest peak memory of all."""
    ordered = sorted(runs, key=lambda r: r["ms_per_it"])
    return {**ordered[len(ordered) // 2], "peak_mib": max(r["peak_mib"] for r in runs)}


def time_to_stop(budget: float, device: str) -> None:
    from selfsample.io import read_scan
    from selfsample.params import JobParams
    from selfsample.pipeline import consolidate

    if not ANCHOR.exists():
        print(f"skipped: {ANCHOR} not found")
        return
    cloud = read_scan(ANCHOR)
    start = time.perf_counter()
    result = consolidate(cloud, JobParams(mode="sharp", time_budget=budget, device=device))
    total = time.perf_counter() - start
    print(
        f"anchor.xyz ({len(cloud.points)} points, sharp, budget {budget:.0f} s, {result.device}): "
        f"stop reason {result.stop_reason.value} after {result.iterations} iterations, "
        f"training {result.train_seconds:.1f} s, total with labels and synthesis {total:.1f} s, "
        f"{len(result.points)} points out"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.speed.training",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--child", nargs=2, metavar=("DEVICE", "SIZE"), help=argparse.SUPPRESS)
    ap.add_argument("--sizes", default="2048,4096,8192,16384")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1, help="children per engine, run in turn; the median is printed")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--engine", default="after", help=argparse.SUPPRESS)
    ap.add_argument("--engines", default="before,after", help="which engines to time, side by side")
    ap.add_argument("--anchor", action="store_true", help="also time a full run to stop on anchor.xyz")
    ap.add_argument("--budget", type=float, default=300.0, help="time budget of the anchor run")
    args = ap.parse_args()
    if args.child:
        device, size = args.child
        print(json.dumps(measure(device, int(size), args.iterations, args.batch, args.threads, args.engine)))
        return

    import torch

    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    engines = args.engines.split(",")
    with tempfile.TemporaryDirectory(prefix="selfsample-before-") as tmp:
        before = unpack_before(Path(tmp)) if "before" in engines else None
        if "before" in engines and before is None:
            print(f"before: skipped (no git history with commit {BEFORE_COMMIT} here)")
            engines.remove("before")
        print(f"load average {os.getloadavg()[0]:.2f}")
        print(
            f"{'engine':6} {'device':6} {'subset':>7} {'batch':>5} {'threads':>7} {'it/s':>8} {'ms/it':>8} "
            f"{'point-it/s':>10} {'peak MiB':>9}"
        )
        for device in devices:
            for size in (int(s) for s in args.sizes.split(",")):
                print_side_by_side(args, device, size, engines, before)
    if args.anchor:
        for device in devices:
            time_to_stop(args.budget, device)


def print_side_by_side(
    args: argparse.Namespace, device: str, size: int, engines: list[str], before: Path | None
) -> None:
    """Each engine's median run; the engines' children take turns, round by round."""
    runs: dict[str, list[dict]] = {e: [] for e in engines}
    for _ in range(args.rounds):
        for engine in engines:
            runs[engine].append(run_child(device, size, args.iterations, args.batch, args.threads, engine, before))
    for engine in engines:
        r = median_run(runs[engine])
        print(
            f"{r['engine']:6} {r['device']:6} {r['subset']:7d} {r['batch']:5d} {r['threads']:7d} "
            f"{r['it_per_s']:8.2f} {r['ms_per_it']:8.1f} {r['point_it_per_s']:10.0f} "
            f"{r['peak_mib']:9.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
