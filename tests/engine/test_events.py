"""The share of training done and the seconds left: whichever limit ends training decides both."""

from __future__ import annotations

import pytest

from selfsample.events import ProgressEvent, Stage, training_progress


def test_a_job_far_into_its_time_budget_reads_as_far_along_whatever_its_iterations():
    fraction, remaining = training_progress(14, 20000, 230.0, 300.0, seconds_per_iteration=230.0 / 14)
    assert fraction == pytest.approx(230 / 300)
    assert remaining == pytest.approx(70.0)


def test_a_job_near_its_iteration_cap_reads_by_iterations():
    fraction, remaining = training_progress(900, 1000, 30.0, 300.0, seconds_per_iteration=30.0 / 900)
    assert fraction == pytest.approx(0.9)
    assert remaining == pytest.approx(100 * 30.0 / 900)


@pytest.mark.parametrize("iteration, elapsed", [(14, 230.0), (900, 30.0), (500, 150.0), (1, 0.5)])
def test_seconds_left_agree_with_the_share_done(iteration, elapsed):
    """Without a resume, elapsed / (elapsed + remaining) is the share, whichever limit binds."""
    fraction, remaining = training_progress(iteration, 1000, elapsed, 300.0, elapsed / iteration)
    assert elapsed / (elapsed + remaining) == pytest.approx(fraction)


def test_the_share_never_leaves_zero_to_one():
    assert training_progress(0, 1000, 0.0, 300.0) == (0.0, 300.0)
    fraction, remaining = training_progress(1200, 1000, 400.0, 300.0, 0.1)
    assert fraction == 1.0 and remaining == 0.0


def test_without_a_budget_only_iterations_count():
    assert training_progress(25, 100, 9.0, None) == (0.25, None)


def test_the_event_carries_its_share_and_budget_into_its_dict():
    d = ProgressEvent(stage=Stage.training, iteration=3, max_iterations=10, time_budget=60.0, fraction=0.5).to_dict()
    assert d["fraction"] == 0.5 and d["time_budget"] == 60.0 and d["stage"] == "training"
