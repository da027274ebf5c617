"""Synthesis variants scored on one trained model (sharp case by default).

    python -m benchmarks.quality.synthesis_check --iterations 2000
    python -m benchmarks.quality.synthesis_check --model bench-out/sharp2000.pt --variants base,avg4

Trains once for a fixed number of iterations (so the figures do not depend
on the machine's speed or load), saves the EMA model, then synthesises
the case's output size with each variant and prints the sharp criteria:

* ``base``: the pipeline's own ``synthesise_output`` with the job's defaults;
* ``p:KEY=VALUE+KEY=VALUE``: the same with job parameters overridden, and
  with module constants where a key is dotted (``p:post_filter=bilateral_flat+edge_weight=1``,
  ``p:selfsample.creases.ROUNDS=1``);
* ``edge:F:W``: synthesise F times the points and keep the output size,
  drawing points labelled sharp (in the output) W times as often: more
  points on the edges, for edge recall;
* ``avgK``: every output point is an input point plus its offset averaged
  over about K subsets that contained it (the issue's "synthesis
  averaging"): less noise, for precision;
* ``sub:N``: synthesis subsets of N points (``synthesis_factor`` = N over
  the training subset's size);
* ``cons:F:Q``: synthesise F times the output size, remembering which
  input point each prediction displaced; drop the share Q of predictions
  farthest from the mean of their input point's predictions (where G
  disagrees with itself), keep the rest as they are (not averaged);
* ``bil:K``: the base output, then K bilateral passes (the post-filter);
* ``selbil:K``: the base output, K bilateral passes only for the points
  its own sharp labels (the pipeline's, on the output) call flat: precision
  of the smoothed flats, the edges left as G made them;
* ``ear:S:E:P``: G makes S (a share) of the points, CGAL's EAR the rest:
  P bilateral passes, then edge-aware upsampling with edge sensitivity E
  (the classical method run on our output).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from . import cases as cases_mod
from .evaluate import build_truth, evaluate

KEYS = (
    "f@0.005",
    "precision@0.005",
    "recall@0.005",
    "nerr_in_out",
    "dist_mean",
    "outlier_share",
    "far_share",
    "curved_normal_err",
    "curved_surface",
    "spurious_edge_share",
)


def _prepared(case: cases_mod.Case, iterations: int):
    from selfsample.io import PointCloud
    from selfsample.params import JobParams
    from selfsample.pipeline import make_trainer, prepare

    params = JobParams(
        mode=case.mode,
        time_budget=604800,
        max_iterations=iterations,
        min_iterations=iterations,
        points=case.target_points,
    )
    prep = prepare(PointCloud(points=case.points.copy(), normals=None), params)
    return prep, make_trainer(prep)


def _finish(prep, new: np.ndarray, n: int, seed: int) -> np.ndarray:
    from selfsample.outliers import drop_outliers
    from selfsample.strays import keep_supported

    return keep_supported(drop_outliers(new, n), prep.unit, n, np.random.default_rng(seed))


def edge_biased(prep, model, n: int, factor: float, weight: float, autocast: bool) -> np.ndarray:
    from selfsample.labels import sharpness
    from selfsample.synthesis import synthesise

    rng = np.random.default_rng(7)
    many = int(n * factor)
    new = _finish(
        prep, synthesise(model, prep.unit, int(many * 1.03), prep.sampler(rng), prep.device, autocast=autocast), many, 7
    )
    score = sharpness(new.astype(np.float64), prep.params.k)
    w = np.where(score > score.mean(), weight, 1.0)
    return new[rng.choice(len(new), n, replace=False, p=w / w.sum())]


@torch.no_grad()
def averaged(prep, model, n: int, passes: int, autocast: bool) -> np.ndarray:
    sampler = prep.sampler(np.random.default_rng(11))
    points = torch.from_numpy(prep.unit.astype(np.float32)).to(prep.device)
    model.eval()
    groups, total = [], 0
    while total < n * 1.03:
        acc, count, drawn = np.zeros((len(prep.unit), 3)), np.zeros(len(prep.unit)), 0
        while drawn < passes * min(len(prep.unit), n):
            idx = sampler.sample_batch(4)[0]
            with torch.autocast(prep.device.type, dtype=torch.bfloat16, enabled=autocast):
                off = model(points[torch.from_numpy(idx).to(prep.device)]).float().cpu().numpy()
            np.add.at(acc, idx.reshape(-1), off.reshape(-1, 3))
            np.add.at(count, idx.reshape(-1), 1)
            drawn += idx.size
        seen = count > 0
        groups.append(prep.unit[seen] + acc[seen] / count[seen, None])
        total += int(seen.sum())
    return _finish(prep, np.concatenate(groups), n, 1)


@torch.no_grad()
def consistent(prep, model, n: int, factor: float, drop: float, autocast: bool) -> np.ndarray:
    sampler = prep.synthesis_sampler(np.random.default_rng(13))
    points = torch.from_numpy(prep.unit.astype(np.float32)).to(prep.device)
    model.eval()
    preds, owners, total = [], [], 0
    while total < n * factor * 1.03:
        idx = sampler.sample_batch(4)[0]
        with torch.autocast(prep.device.type, dtype=torch.bfloat16, enabled=autocast):
            off = model(points[torch.from_numpy(idx).to(prep.device)]).float().cpu().numpy()
        preds.append(prep.unit[idx.reshape(-1)] + off.reshape(-1, 3))
        owners.append(idx.reshape(-1))
        total += idx.size
    y, owner = np.concatenate(preds), np.concatenate(owners)
    acc, count = np.zeros((len(prep.unit), 3)), np.zeros(len(prep.unit))
    np.add.at(acc, owner, y)
    np.add.at(count, owner, 1)
    dev = np.linalg.norm(y - acc[owner] / count[owner, None], axis=1)
    dev[count[owner] < 2] = np.median(dev)  # a lone prediction: no evidence either way
    keep = np.argsort(dev, kind="stable")[: int(len(y) * (1 - drop))]
    return _finish(prep, y[keep], n, 1)


def _with_overrides(spec: str, prep, model, n: int, autocast: bool) -> np.ndarray:
    import dataclasses
    import importlib

    from selfsample.pipeline import synthesise_output

    from .__main__ import _param

    params, constants = {}, []
    for key, value in (_param(pair) for pair in spec.split("+")):
        if "." in key:
            module, attr = key.rsplit(".", 1)
            constants.append((importlib.import_module(module), attr, value))
        else:
            params[key] = value
    saved = [(mod, attr, getattr(mod, attr)) for mod, attr, _ in constants]
    try:
        for mod, attr, value in constants:
            setattr(mod, attr, value)
        other = dataclasses.replace(prep, params=prep.params.model_copy(update=params))
        return synthesise_output(other, model, n, autocast=autocast)[0]
    finally:
        for mod, attr, value in saved:
            setattr(mod, attr, value)


def run_variant(name: str, prep, model, n: int, autocast: bool) -> np.ndarray:
    from selfsample.pipeline import synthesise_output

    if name == "base":
        return synthesise_output(prep, model, n, autocast=autocast)[0]
    if name.startswith("p:"):
        return _with_overrides(name[2:], prep, model, n, autocast)
    if name.startswith("edge:"):
        _, factor, weight = name.split(":")
        return prep.frame.from_unit(edge_biased(prep, model, n, float(factor), float(weight), autocast))
    if name.startswith("avg"):
        return prep.frame.from_unit(averaged(prep, model, n, int(name[3:]), autocast))
    if name.startswith("cons:"):
        _, factor, drop = name.split(":")
        return prep.frame.from_unit(consistent(prep, model, n, float(factor), float(drop), autocast))
    if name.startswith("sub:"):
        # synthesis subsets of another size than training's
        import dataclasses

        factor = int(name[4:]) / prep.subset_size
        params = prep.params.model_copy(update={"synthesis_factor": factor})
        return synthesise_output(dataclasses.replace(prep, params=params), model, n, autocast=autocast)[0]
    if name.startswith("bil:"):
        from selfsample.postfilter import bilateral_filter

        return bilateral_filter(synthesise_output(prep, model, n, autocast=autocast)[0], int(name[4:]))[0]
    if name.startswith("selbil:"):
        from selfsample.labels import label_points
        from selfsample.postfilter import bilateral_filter

        own = synthesise_output(prep, model, n, autocast=autocast)[0]
        smooth = bilateral_filter(own, int(name[7:]))[0]
        sharp = label_points(own, prep.params.mode, prep.params.k)
        return np.where(sharp[:, None], own, smooth)
    if name.startswith("ear:"):
        # ear:SHARE:SENS:PASSES: G makes SHARE of the points, CGAL's EAR
        # (PASSES bilateral passes, then edge-aware upsampling) the rest.
        from . import baselines

        _, share, sens, passes = name.split(":")
        own = synthesise_output(prep, model, int(n * float(share)), autocast=autocast)[0]
        return baselines.ear(
            own,
            n,
            outliers=False,
            edge_sensitivity=float(sens),
            sharpness_angle=30.0,
            bilateral_iterations=int(passes),
        )
    raise SystemExit(
        f"unknown variant {name!r} (base, p:K=V+K=V, edge:F:W, avgK, cons:F:Q, sub:N, bil:K, selbil:K, ear:S:E:P)"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.quality.synthesis_check",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--case", default="sharp")
    p.add_argument("--iterations", type=int, default=2000)
    p.add_argument("--model", type=Path, help="saved EMA model: loaded if it exists, else trained and saved")
    p.add_argument("--variants", default="base,edge:2:2,edge:3:4,avg4")
    args = p.parse_args(argv)
    case = cases_mod.build_case(args.case, cases_mod.data_dir())
    truth = build_truth(case)
    prep, trainer = _prepared(case, args.iterations)
    model = trainer.ema.module
    if args.model and args.model.exists():
        model.load_state_dict(torch.load(args.model)["ema"])
    else:
        trainer.run()
        if args.model:
            args.model.parent.mkdir(parents=True, exist_ok=True)
            torch.save({"ema": model.state_dict()}, args.model)
    print("| variant | " + " | ".join(KEYS) + " |")
    print("|---" * (len(KEYS) + 1) + "|")
    for name in args.variants.split(","):
        m = evaluate(
            case, truth, run_variant(name, prep, model, case.target_points, trainer.use_autocast), seed=0
        ).measures
        print(f"| {name} | " + " | ".join(f"{m.get(k, float('nan')):.4f}" for k in KEYS) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
