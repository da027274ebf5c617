"""The scaling benchmark's bookkeeping: step times from event marks, and a page per size."""

from benchmarks.speed.scaling import _step_seconds
from benchmarks.speed.scaling_report import markdown


def test_each_step_runs_until_the_next_event_and_repeated_steps_add_up():
    marks = [(0.0, "outliers"), (1.0, "labels"), (3.0, "training"), (10.0, "training"), (12.0, "synthesis")]
    marks += [(15.0, "done"), (15.5, "writing"), (16.0, "end")]
    assert _step_seconds(marks) == {"outliers": 1.0, "labels": 2.0, "training": 9.0, "synthesis": 3.0, "writing": 0.5}


def test_the_page_has_a_row_per_size_in_size_order_with_ear_where_it_ran():
    engine = {"steps": {"training": 300.0}, "seconds": 320.0, "longest_silence": 4.0, "peak_rss_gb": 0.7}
    engine |= {"points_out": 80000, "quality": {"nerr_out": 6.0, "dist_mean": 0.0004}}
    rows = {
        "flange:100000": {"input": {"quality": {"nerr_out": 7.7}}, "engine": {**engine, "points_out": 400000}},
        "flange:20000": {
            "input": {"quality": {"nerr_out": 22.3}},
            "engine": engine,
            "ear": {"seconds": 1.9, "peak_rss_gb": 0.16, "quality": {"nerr_out": 21.1}},
        },
    }
    page = markdown(rows)
    lines = [line for line in page.splitlines() if line.startswith("| flange |")]
    assert [line.split("|")[2].strip() for line in lines] == ["20,000", "100,000", "20,000", "100,000"]
    assert "| 2 | 0.16 |" in lines[0] and "| – | – |" in lines[1]
    assert "22.3 / 6.0 / 21.1" in lines[2] and "7.7 / 6.0 / –" in lines[3]


def test_prepare_saves_the_input_and_score_rates_an_engine_output_left_beside_it(tmp_path, capsys):
    """The engine alone at millions of points: its input made first, its output scored after."""
    import json
    import shutil

    from benchmarks.speed.scaling import main

    assert main(["--prepare", "--sizes", "3000", "--out", str(tmp_path)]) == 0
    shutil.copy(tmp_path / "input-3000.npy", tmp_path / "engine-3000.npy")  # the raw scan as the "output"
    capsys.readouterr()
    assert main(["--score", "--sizes", "3000", "--out", str(tmp_path)]) == 0
    quality = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["flange:3000"]
    assert quality["input"] == quality["engine"] and quality["input"]["dist_mean"] > 0
