"""Training-step time under each OpenMP wait policy, side by side.

    python -m benchmarks.speed.contention            # on the machine as it is
    python -m benchmarks.speed.contention --load 4   # with 4 busy processes beside it

Why: torch's OpenMP threads spin while waiting by default. On a shared CPU
(a worker beside the API, Redis or other workers) that collapses; the
engine therefore sets OMP_WAIT_POLICY=PASSIVE unless the environment says
otherwise (selfsample/__init__.py). Each policy runs in a fresh
subprocess, since the policy is read once when torch loads.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def child(iterations: int) -> dict:
    import numpy as np
    import torch

    from selfsample.train import TrainConfig, Trainer

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(20000, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    cfg = TrainConfig(
        subset_size=2048,
        target_size=8192,
        batch_size=2,
        lr=1e-3,
        max_iterations=10**9,
        min_iterations=0,
        time_budget=1e9,
        eval_interval=10**9,
        patience=10,
        p_target=0.5,
        p_source=0.5,
        seed=0,
    )
    trainer = Trainer(pts, None, cfg, torch.device("cpu"))
    trainer.step()
    times = []
    for _ in range(iterations):
        t0 = time.perf_counter()
        trainer.step()
        times.append(time.perf_counter() - t0)
    return {"threads": torch.get_num_threads(), "median_s": sorted(times)[len(times) // 2]}


def _burn(stop_at: float) -> None:
    while time.time() < stop_at:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.speed.contention",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--load", type=int, default=0, help="busy processes to run beside the measurement")
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.iterations)))
        return
    burners = [mp.Process(target=_burn, args=(time.time() + 600,)) for _ in range(args.load)]
    for b in burners:
        b.start()
    try:
        print(
            f"subset 2048, target 8192, batch 2; {args.load} busy processes beside; load avg {os.getloadavg()[0]:.1f}"
        )
        for policy in ("ACTIVE", "PASSIVE"):
            env = dict(os.environ, OMP_WAIT_POLICY=policy)
            out = subprocess.run(
                [sys.executable, "-m", "benchmarks.speed.contention", "--child", "--iterations", str(args.iterations)],
                cwd=REPO,
                env=env,
                capture_output=True,
                text=True,
                check=True,
            )
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"OMP_WAIT_POLICY={policy:7} threads={r['threads']} median {r['median_s']:.3f} s/iteration")
    finally:
        for b in burners:
            b.terminate()


if __name__ == "__main__":
    main()
