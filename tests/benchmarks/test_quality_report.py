"""The report reads the issue's criteria off the rows correctly."""

from __future__ import annotations

from benchmarks.quality.report import criteria, kind_table


def row(**metrics):
    return {"status": "ok", "seconds": 1.0, "metrics": metrics}


def results(ours_f: float, ours_iqr: float) -> dict:
    return {
        "cases": {"sharp": {"kind": "sharp"}, "sparse": {"kind": "sparse"}},
        "runs": {
            "sharp": {
                "ear": row(**{"f@0.005": 0.8, "nerr_in_out": 20.0}),
                "ear-edge": row(**{"f@0.005": 0.9, "nerr_in_out": 22.0}),
                "ours": row(**{"f@0.005": ours_f, "nerr_in_out": 15.0}),
            },
            "sparse": {
                "input": row(density_iqr=10.0, coverage_p95=0.01),
                "wlop": row(density_iqr=10.0, coverage_p95=0.01),
                "ours": row(density_iqr=ours_iqr, coverage_p95=0.009),
                "ear-edge": {"status": "skipped", "reason": "not run on sparse cases"},
            },
        },
    }


def verdicts(lines: list[str]) -> dict[str, str]:
    return {line.split(" | ")[0].lstrip("| "): line.rstrip(" |").split(" | ")[-1] for line in lines[2:]}


def test_sharp_f_is_judged_against_the_better_of_the_two_ears():
    got = verdicts(criteria(results(ours_f=0.85, ours_iqr=4.0)))
    assert got["sharp: edge F@0.005 above the best EAR's (ear, ear-edge)"] == "no"  # 0.85 < 0.9
    assert got["sharp: sharp-region normal error (in+out) below the best EAR's"] == "yes"  # 15 < 20


def test_sparse_needs_a_two_and_a_half_fold_tighter_density():
    assert (
        verdicts(criteria(results(0.95, ours_iqr=4.0)))[
            "sparse: density IQR at least 2.5x tighter than the input's (input IQR / IQR)"
        ]
        == "yes"
    )
    assert (
        verdicts(criteria(results(0.95, ours_iqr=4.1)))[
            "sparse: density IQR at least 2.5x tighter than the input's (input IQR / IQR)"
        ]
        == "no"
    )


def test_a_method_not_meant_for_a_kind_gets_no_row_and_no_note():
    table = "\n".join(kind_table(results(0.9, 4.0), "sparse"))
    assert "| ours |" in table and "| input |" in table
    assert "ear-edge" not in table
    assert "| 2.5 |" in table  # input IQR / IQR of ours
