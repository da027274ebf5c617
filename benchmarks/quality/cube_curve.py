"""Learning curve on a noisy cube: distance of synthesised points to the true surface.

    python -m benchmarks.quality.cube_curve denoise --iterations 400
    python -m benchmarks.quality.cube_curve sharp --points 4000 --subset 2000 --target 2000

The cube [-1, 1]^3 has an exact surface, so every 100 iterations this
prints the mean and 95th percentile distance of a synthesised cloud (the
input's size) to that surface, and the share of points within 0.1 of an
edge, next to the same figures for the noisy input. This is the instrument
behind the engine's design notes in docs/method.md (source-distributed
synthesis, full-resolution first level, larger targets).

The two measures are the engine tests' own (``harness/shapes.py``,
in the package that tests and benchmarks share), so a test's threshold and a
figure here mean the same thing.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from harness.shapes import cube_distance, near_edge_share


def noisy_cube(n: int, noise: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    pts[np.arange(n), rng.integers(0, 3, n)] = rng.choice([-1.0, 1.0], n)
    return pts + rng.normal(0.0, noise, pts.shape)


def describe(p: np.ndarray) -> str:
    d = cube_distance(p)
    return f"mean {d.mean():.4f} p95 {np.percentile(d, 95):.4f} edge share {near_edge_share(p):.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.quality.cube_curve",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("mode", choices=["sharp", "denoise"])
    ap.add_argument("--iterations", type=int, default=400)
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--subset", type=int, default=2048)
    ap.add_argument("--target", type=int, default=None, help="target size (default: 4x subset, within the input)")
    args = ap.parse_args()

    import torch  # the engine loads only once the arguments are good (--help answers at once)

    from selfsample.frame import fit_frame
    from selfsample.labels import label_points
    from selfsample.params import MODE_DEFAULTS, Mode
    from selfsample.sampling import SubsetSampler
    from selfsample.synthesis import synthesise
    from selfsample.train import TrainConfig, Trainer

    raw = noisy_cube(args.points, args.noise)
    frame = fit_frame(raw)
    pts = frame.to_unit(raw)
    d = MODE_DEFAULTS[Mode(args.mode)]
    labels = label_points(pts, "sharp", d.k) if args.mode == "sharp" else None
    target = args.target or min(4 * args.subset, args.points - args.subset)
    cfg = TrainConfig(
        subset_size=args.subset,
        target_size=target,
        batch_size=d.batch_size,
        lr=d.lr,
        max_iterations=args.iterations,
        min_iterations=0,
        time_budget=1e9,
        eval_interval=100,
        patience=10**6,
        p_target=d.p_target,
        p_source=d.p_source,
        seed=0,
    )
    trainer = Trainer(pts, labels, cfg, torch.device("cpu"))
    print(f"{args.mode}: {args.points} points, noise {args.noise}, subset {args.subset}, target {target}")
    print(f"input           {describe(raw)}", flush=True)
    start = time.monotonic()
    while trainer.iteration < args.iterations:
        for _ in range(100):
            trainer.step()
        sources = SubsetSampler(
            labels, args.subset, d.p_target, d.p_source, np.random.default_rng(1), n_points=len(pts), target_size=target
        )
        out = frame.from_unit(synthesise(trainer.ema.module, pts, len(pts), sources, torch.device("cpu")))
        print(f"it {trainer.iteration:5d} {time.monotonic() - start:6.0f}s {describe(out)}", flush=True)


if __name__ == "__main__":
    main()
