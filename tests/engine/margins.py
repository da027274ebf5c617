"""How far the engine tests' quality figures sit from their bounds, over seeds and threads.

    .venv/bin/python -m tests.engine.margins                  # 10 seeds, 1 and 2 torch threads
    .venv/bin/python -m tests.engine.margins --seeds 3 --threads 1 --bf16 on
    .venv/bin/python -m tests.engine.margins --sweep --jobs 2 # every other engine test's checks

A test with a fixed seed still depends on the machine: its CPU kernels, its
thread count, and whether it has bf16 units (then training runs under bf16
autocast, ``selfsample.pipeline.CPU_BF16``) change the floating-point sums, so
training takes another path.
This runs each test's own measure (the functions in ``test_pipeline.py``) with
other seeds (other shapes and other training seeds) at each thread count, and
prints, per figure, the bound, the value the test sees (seed 0, one thread),
the worst value seen and where. Not a test: minutes of training.

``--sweep`` does the same for the tests that bound figures through
``tests.engine.figures.check``: it runs them under pytest once per seed offset
and thread count, with the figures recorded instead of asserted (see
``tests/engine/figures.py`` and the ``seed_of`` fixture), and lists any other
assertion that failed on the way.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

from selfsample import pipeline
from tests.engine import test_pipeline as tp
from tests.engine.conftest import SEED_ENV, THREADS_ENV
from tests.engine.figures import COMPARE, MARGINS_ENV

MEASURES: dict[str, tuple[Callable[[int], dict[str, float]], tp.Bounds]] = {
    "denoise": (lambda s: tp.denoise_on_the_cube(s)[0], tp.DENOISE),
    "sharp": (lambda s: tp.sharp_on_the_cube(s)[0], tp.SHARP),
    "post_filters": (tp.post_filters_on_the_cube, tp.POST_FILTERS),
    "outliers": (tp.outliers_around_the_cube, tp.OUTLIERS),
    "bilateral": (tp.bilateral_post_filter_on_the_cube, tp.BILATERAL),
    "even_density": (lambda s: {"spread": tp.even_density_spread(s)}, tp.EVEN_DENSITY),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.engine.margins", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--threads", default="1,2", help="torch thread counts, comma separated")
    parser.add_argument(
        "--bf16", choices=("auto", "on", "off"), default="auto", help="CPU bf16 autocast (auto: as this CPU has it)"
    )
    parser.add_argument("--only", default=None, help="measures to run, comma separated: " + ", ".join(MEASURES))
    parser.add_argument("--sweep", action="store_true", help="sweep the tests that use figures.check instead")
    parser.add_argument("--files", default=None, help="with --sweep: tests, comma separated (default: every check)")
    parser.add_argument("--jobs", type=int, default=1, help="with --sweep: pytest runs at once")
    parser.add_argument("--json", default=None, help="with --sweep: also write every recorded figure here")
    args = parser.parse_args(argv)
    if args.sweep:
        files = args.files.split(",") if args.files else checked_tests()
        threads = [int(n) for n in args.threads.split(",")]
        return sweep(files, args.seeds, threads, args.jobs, args.json)
    names = args.only.split(",") if args.only else list(MEASURES)
    if args.bf16 != "auto":
        pipeline.CPU_BF16 = args.bf16 == "on"
    print(f"bf16 autocast on CPU: {pipeline.CPU_BF16}")
    print("| measure | figure | bound | seed 0, 1 thread | worst | worst at (seed, threads) | failures |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        measure, bounds = MEASURES[name]
        seen: dict[str, list[tuple[float, int, int]]] = {k: [] for k in bounds}
        start = time.monotonic()
        for threads in (int(n) for n in args.threads.split(",")):
            torch.set_num_threads(threads)
            for seed in range(args.seeds):
                for figure, value in measure(seed).items():
                    if figure in seen:
                        seen[figure].append((float(value), seed, threads))
        for figure, (op, bound) in bounds.items():
            values = seen[figure]
            lower_is_better = op.startswith("<")
            worst = max(values) if lower_is_better else min(values)
            failures = sum(not COMPARE[op](v, bound) for v, _, _ in values)
            first = next((v for v, s, n in values if s == 0 and n == 1), float("nan"))
            print(
                f"| {name} | {figure} | {op} {bound:g} | {first:.4g} | {worst[0]:.4g} | "
                f"({worst[1]}, {worst[2]}) | {failures} of {len(values)} |",
                flush=True,
            )
        print(f"<!-- {name}: {time.monotonic() - start:.0f} s -->", flush=True)
    return 0


def _sweepable(source: str) -> bool:
    return "check(" in source or "seed_of" in source


def checked_tests() -> list[str]:
    """Node ids of the tests (outside test_pipeline.py) that check a figure or draw through ``seed_of``."""
    here = Path(__file__).resolve().parent
    found = []
    for path in sorted(here.glob("test_*.py")):
        if path.name == "test_pipeline.py" or "figures import check" not in path.read_text():
            continue
        module = importlib.import_module(f"tests.engine.{path.stem}")
        for name, fn in vars(module).items():
            if name.startswith("test_") and callable(fn) and _sweepable(inspect.getsource(fn)):
                found.append(f"{path.relative_to(here.parents[1])}::{name}")
    return found


def run_once(files: list[str], seed: int, threads: int) -> tuple[list[dict], list[str]]:
    """One pytest run at a seed offset and thread count: its recorded figures and its other failures."""
    with tempfile.NamedTemporaryFile(suffix=".jsonl", delete=False) as record:
        path = record.name
    env = {
        **os.environ,
        SEED_ENV: str(seed),
        THREADS_ENV: str(threads),
        MARGINS_ENV: path,
        "OMP_NUM_THREADS": str(threads),
    }
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=-ra", *files]
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    rows = [{**json.loads(line), "seed": seed, "threads": threads} for line in Path(path).read_text().splitlines()]
    Path(path).unlink()
    failed = [
        f"{m.group(1)} (seed {seed}, {threads} threads)" for m in re.finditer(r"^FAILED (\S+)", done.stdout, re.M)
    ]
    return rows, failed


def sweep(files: list[str], seeds: int, threads: list[int], jobs: int, json_out: str | None = None) -> int:
    started = time.monotonic()
    runs = [(seed, n) for n in threads for seed in range(seeds)]
    with ThreadPoolExecutor(jobs) as pool:
        results = list(pool.map(lambda run: run_once(files, *run), runs))
    rows = [row for found, _ in results for row in found]
    failed = [line for _, lines in results for line in lines]
    if json_out:
        Path(json_out).write_text(json.dumps({"rows": rows, "failed": failed}))
    print(f"{len(files)} tests, seed offsets 0..{seeds - 1}, threads {threads}: {time.monotonic() - started:.0f} s")
    print("| test | figure | bound | seed 0, 1 thread | worst | worst at (seed, threads) | failures |")
    print("|---|---|---|---|---|---|---|")
    keys = dict.fromkeys((r["test"], r["figure"]) for r in rows)
    for test, figure in keys:
        seen = [r for r in rows if (r["test"], r["figure"]) == (test, figure)]
        op, bound = seen[0]["op"], seen[0]["bound"]
        worst = (max if op.startswith("<") else min)(seen, key=lambda r: r["value"])
        first = next((r["value"] for r in seen if r["seed"] == 0 and r["threads"] == 1), float("nan"))
        failures = sum(not COMPARE[op](r["value"], bound) for r in seen)
        print(
            f"| {test.split('::', 1)[1]} | {figure} | {op} {bound:g} | {first:.4g} | {worst['value']:.4g} | "
            f"({worst['seed']}, {worst['threads']}) | {failures} of {len(seen)} |"
        )
    for line in failed:
        print(f"other assertion failed: {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
