"""How far the pipeline tests' quality figures sit from their bounds, over seeds and threads.

    .venv/bin/python -m tests.engine.margins                  # 10 seeds, 1 and 2 torch threads
    .venv/bin/python -m tests.engine.margins --seeds 3 --threads 1 --bf16 on

A test with a fixed seed still depends on the machine: its CPU kernels, its
thread count, and whether it has bf16 units (then training runs under bf16
autocast, ``selfsample.pipeline.CPU_BF16``) change the floating-point sums, so
training takes another path.
This runs each test's own measure (the functions in ``test_pipeline.py``) with
other seeds (other shapes and other training seeds) at each thread count, and
prints, per figure, the bound, the value the test sees (seed 0, one thread),
the worst value seen and where. Not a test: minutes of training.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

from selfsample import pipeline
from tests.engine import test_pipeline as tp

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
    args = parser.parse_args(argv)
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
            failures = sum(not tp.COMPARE[op](v, bound) for v, _, _ in values)
            first = next((v for v, s, n in values if s == 0 and n == 1), float("nan"))
            print(
                f"| {name} | {figure} | {op} {bound:g} | {first:.4g} | {worst[0]:.4g} | "
                f"({worst[1]}, {worst[2]}) | {failures} of {len(values)} |",
                flush=True,
            )
        print(f"<!-- {name}: {time.monotonic() - start:.0f} s -->", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
