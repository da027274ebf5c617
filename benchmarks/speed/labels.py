"""Seconds the labelling takes at 100k and 1M points: the paper's method must not be the bottleneck.

Run:  python -m benchmarks.speed.labels [--sizes 100000 1000000] [--k 40]

The cloud is the surface of a cube (points on its faces with a little noise),
so the sharp labels have edges to find and the density is uniform enough that
kNN queries behave like a real scan's. Each figure is one wall-clock run of
the public function, on however many cores the machine gives.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def cube_surface(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (n, 3))
    axis = rng.integers(0, 3, n)
    points[np.arange(n), axis] = rng.choice([-1.0, 1.0], n)
    return points + rng.normal(0.0, 0.002, (n, 3))


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    start = time.perf_counter()
    result = fn(*args, **kwargs)
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.speed.labels", description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--k", type=int, default=40, help="neighbours for normals and sharpness")
    parser.add_argument("--k-density", type=int, default=10, help="neighbours for density")
    args = parser.parse_args()

    from selfsample.labels import density, estimate_normals, label_points, sharpness  # after --help
    from selfsample.sampling import SubsetSampler

    print(f"cores available: {len(os.sched_getaffinity(0))}")
    print(
        f"{'points':>9} {'normals':>9} {'sharpness':>10} {'sharp labels':>13} "
        f"{'density':>9} {'sparse labels':>14} {'sample 1 pair':>14}"
    )
    for n in args.sizes:
        points = cube_surface(n)
        t_normals, normals = timed(estimate_normals, points, args.k)
        t_sharp, _ = timed(sharpness, points, args.k, normals)
        t_sharp_labels, sharp = timed(label_points, points, "sharp", args.k, 0)
        t_density, _ = timed(density, points, args.k_density)
        t_sparse_labels, _ = timed(label_points, points, "sparse", args.k_density, 0)
        m = min(4096, n // 2)
        sampler = SubsetSampler(sharp, m, 0.85, 0.2, np.random.default_rng(0))
        repeats = 200
        t_sample, _ = timed(lambda sampler=sampler, repeats=repeats: [sampler.sample() for _ in range(repeats)])
        print(
            f"{n:>9} {t_normals:>8.2f}s {t_sharp:>9.2f}s {t_sharp_labels:>12.2f}s "
            f"{t_density:>8.2f}s {t_sparse_labels:>13.2f}s {1000 * t_sample / repeats:>11.2f}ms"
        )
    print(
        "sharpness reuses the given normals; 'sharp labels' and 'sparse labels' are the full "
        "label_points runs the pipeline makes; sampling: subsets of 4096, p_T/p_S = 0.85/0.2"
    )


if __name__ == "__main__":
    main()
