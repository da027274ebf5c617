"""What flows out of the engine while it works, and what flows in.

The engine never talks to Redis, HTTP or a terminal. Callers pass a
``ProgressCallback`` that receives :class:`ProgressEvent` values and a
``StopRequest`` the loop polls between iterations; the worker turns events
into throttled Redis writes, the CLI into a tqdm bar.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from enum import Enum
from typing import Any


class Stage(str, Enum):
    preparing = "preparing"  # reading, normalising, labelling
    training = "training"
    synthesising = "synthesising"
    done = "done"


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

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["stage"] = self.stage.value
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


class JobCanceled(Exception):
    """Raised by the pipeline when the caller's StopRequest asked it to stop."""
