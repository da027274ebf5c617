"""Why the CGAL baselines run with the settings they do: a small sweep.

    python -m benchmarks.quality.sweep [--cases sharp,sparse] [--points 20000]

prints one line per setting with the measures the report uses, for WLOP's
radius and EAR's edge sensitivity / sharpness angle. The README's
"Baseline settings" section quotes its output.
"""

from __future__ import annotations

import argparse
import time

from . import baselines as b
from .cases import CASE_POINTS, build_case, data_dir
from .evaluate import build_truth, evaluate

WLOP_RADII = (2.0, 4.0, 8.0)  # average spacings
EAR_SETTINGS = ((0.0, 25.0), (0.5, 30.0), (1.0, 25.0))  # (edge sensitivity, sharpness angle)


def line(name: str, res: dict, seconds: float) -> str:
    return (
        f"{name:28s} F@0.005={res.get('f@0.005', float('nan')):.3f} "
        f"nerr={res.get('nerr_in_out', float('nan')):5.2f} dist={res['dist_mean']:.4f} "
        f"IQR={res['density_iqr']:.3g} IQR/med={res['density_rel_iqr']:.2f} "
        f"cov95={res['coverage_p95']:.4f} {seconds:5.1f}s"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.quality.sweep", description=__doc__)
    p.add_argument("--cases", default="sharp,sparse")
    p.add_argument("--points", type=int, default=CASE_POINTS)
    args = p.parse_args(argv)
    if b.cgal_missing():
        p.error(b.cgal_missing())
    for name in args.cases.split(","):
        case = build_case(name, data_dir(), points=args.points)
        truth = build_truth(case)
        print(f"# {name}: {case.description}", flush=True)
        for r in WLOP_RADII:
            t = time.perf_counter()
            out = b.wlop(case.points, outliers=case.has_outliers, radius_spacings=r)
            print(
                line(f"wlop radius={r:g} spacings", evaluate(case, truth, out).measures, time.perf_counter() - t),
                flush=True,
            )
        for sens, angle in EAR_SETTINGS:
            t = time.perf_counter()
            out = b.ear(
                case.points,
                case.target_points,
                outliers=case.has_outliers,
                edge_sensitivity=sens,
                sharpness_angle=angle,
            )
            print(
                line(
                    f"ear sens={sens:g} angle={angle:g}", evaluate(case, truth, out).measures, time.perf_counter() - t
                ),
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
