"""What flows out of the engine while it works, and what flows in.

The engine never talks to Redis, HTTP or a terminal. Callers pass a
``ProgressCallback`` that receives :class:`ProgressEvent` values and a
``StopRequest`` the loop polls between iterations; the worker turns events
into throttled Redis writes, the CLI into a tqdm bar.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Any


class Stage(str, Enum):
    """The job's coarse state: one per job state a record can show."""

    preparing = "preparing"  # reading, normalising, outliers, labelling
    training = "training"
    synthesising = "synthesising"  # synthesis, post-filter, orientation, mesh, writing
    done = "done"


class Step(str, Enum):
    """One unit of work with a limit of its own, so a bar can show its share.

    Each step reports ``step_fraction`` from 0 to 1 as it goes (and never
    stays silent for long: the slow ones report per chunk or per tile), so
    no stage freezes a progress bar on a large scan.
    """

    reading = "reading"
    outliers = "outliers"
    labels = "labels"
    training = "training"
    synthesis = "synthesis"
    post_filter = "post_filter"
    orientation = "orientation"
    mesh = "mesh"
    writing = "writing"


#: The coarse stage each step belongs to.
STEP_STAGE = {
    Step.reading: Stage.preparing,
    Step.outliers: Stage.preparing,
    Step.labels: Stage.preparing,
    Step.training: Stage.training,
    Step.synthesis: Stage.synthesising,
    Step.post_filter: Stage.synthesising,
    Step.orientation: Stage.synthesising,
    Step.mesh: Stage.synthesising,
    Step.writing: Stage.synthesising,
}


class StopReason(str, Enum):
    """Why training ended; recorded in results and job records."""

    converged = "converged"  # the novelty criterion said stop
    time_budget = "time_budget"
    max_iterations = "max_iterations"
    canceled = "canceled"


@dataclass(frozen=True)
class ProgressEvent:
    stage: Stage
    iteration: int = 0
    max_iterations: int = 0
    loss: float | None = None  # running mean of the training Chamfer loss
    novelty: float | None = None  # latest novelty score (see selfsample.novelty)
    elapsed: float = 0.0  # seconds since training started
    remaining: float | None = None  # estimated seconds of training left
    stop_reason: StopReason | None = None
    message: str | None = None
    time_budget: float | None = None  # seconds of training at most
    fraction: float | None = None  # share of training done, 0..1 (see training_progress)
    step: Step | None = None  # the unit of work under way
    step_fraction: float | None = None  # share of that step done, 0..1

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["stage"] = self.stage.value
        d["step"] = self.step.value if self.step else None
        d["stop_reason"] = self.stop_reason.value if self.stop_reason else None
        return d


def training_progress(
    iteration: int,
    max_iterations: int,
    elapsed: float,
    time_budget: float | None,
    seconds_per_iteration: float | None = None,
) -> tuple[float, float | None]:
    """(share of training done, estimated seconds left).

    Training ends at whichever limit comes first, the iteration cap or the
    time budget, so the share is the larger of the two shares: a job 230 s
    into a 300 s budget is 77% done even if it ran 14 of 20000 iterations.
    The seconds left are the smaller of the time left in the budget and
    the iterations left at the current pace; without a resume the two
    agree exactly (``fraction == elapsed / (elapsed + remaining)``), since
    the limit with the larger share is the one with the less time left.
    """
    by_time = elapsed / time_budget if time_budget else 0.0
    by_iter = iteration / max_iterations if max_iterations else 0.0
    fraction = min(max(by_time, by_iter, 0.0), 1.0)
    left = [max(time_budget - elapsed, 0.0)] if time_budget else []
    if seconds_per_iteration is not None and max_iterations:
        left.append(max(max_iterations - iteration, 0) * seconds_per_iteration)
    return fraction, (min(left) if left else None)


ProgressCallback = Callable[[ProgressEvent], None]
StopRequest = Callable[[], bool]
#: How the engine's stages report inside a step: ``report(step, share done)``.
StepReport = Callable[[Step, float], None]


def step_event(step: Step, share: float, message: str | None = None, **fields: Any) -> ProgressEvent:
    """An event for ``share`` (0..1) of ``step`` done, in the step's stage."""
    return ProgressEvent(
        stage=STEP_STAGE[step], step=step, step_fraction=min(max(share, 0.0), 1.0), message=message, **fields
    )


def no_report(step: Step, share: float) -> None:
    """A StepReport that reports nowhere."""


Share = Callable[[float], None]
"""How far one piece of work inside a step is (0..1). The long loops over a
cloud's points take one, so that no step goes quiet for longer than one
chunk takes, whatever the cloud's size."""


def within(share: Share | None, start: float, end: float) -> Share | None:
    """``share`` for a part of the work that runs from ``start`` to ``end`` of it."""
    if share is None:
        return None
    return lambda done: share(start + (end - start) * done)


def chunk_starts(n: int, size: int, share: Share | None = None) -> Iterator[int]:
    """``range(0, n, size)``, telling ``share`` how much is done after each chunk."""
    for start in range(0, n, size):
        yield start
        if share is not None:
            share(min(start + size, n) / n)


class JobCanceled(Exception):
    """Raised by the pipeline when the caller's StopRequest asked it to stop."""
