"""kill -9 at every stage of a job's life, several times in a row: the job still succeeds.

One job, four kills in a row: while it prepares (the whole worker dies, as in a
machine loss), at a random training iteration (only the job process dies, as
with the OOM killer), while it synthesises (the whole worker) and while its
results are written (the job process). The driver is
:mod:`benchmarks.reliability.chaos`; its long run (many jobs, random plans) is
``python -m benchmarks.reliability.chaos``.
"""

from __future__ import annotations

import random

import pytest

from benchmarks.reliability.chaos import CHAOS_JOB, STAGES, Chaos
from harness.settings import fast_settings
from harness.shapes import write_cube

pytestmark = pytest.mark.slow

PLAN = [("preparing", "worker"), ("training", "horse"), ("synthesising", "worker"), ("writing", "horse")]


@pytest.fixture(scope="module")
def service_settings(redis_server, tmp_path_factory):
    """Enough retries for every kill of the plan."""
    return fast_settings(tmp_path_factory.mktemp("kills"), redis_server.url, max_retries=len(PLAN) + 2)


def test_job_killed_at_every_stage_in_a_row_succeeds_from_its_checkpoints(service_settings, workers, tmp_path):
    assert [stage for stage, _ in PLAN] == list(STAGES)
    chaos = Chaos(service_settings, workers, rng=random.Random(7))
    outcome = chaos.run(write_cube(tmp_path / "cube.ply"), PLAN)

    assert [k.stage for k in outcome.kills] == list(STAGES), "every stage was hit"
    assert outcome.state == "succeeded", outcome.error
    # Each kill costs at most one attempt; a worker killed while it was still
    # taking the job (before the attempt registered) costs none.
    assert len(PLAN) <= outcome.attempts <= len(PLAN) + 1
    assert outcome.partial_files == [], "a file under a final name was incomplete"
    assert outcome.regressions == [], "a resumed attempt restarted training below its checkpoint"
    training_kill = outcome.kills[1]
    assert training_kill.checkpoint_iteration is not None and training_kill.checkpoint_iteration >= 5
    # killed after training had ended: every later attempt resumes from the final checkpoint
    final = int(CHAOS_JOB["max_iterations"])
    # (a kill while the result is written may land after the stored checkpoint
    # was already cleaned up; the resume below shows nothing retrained)
    assert outcome.kills[2].checkpoint_iteration == final
    assert outcome.kills[3].checkpoint_iteration in (final, None)
    assert outcome.resumed_from == final and outcome.iterations == final
    assert outcome.result_points == int(CHAOS_JOB["points"])
