"""What flows out of the engine while it works, and what flows in.

The engine never talks to Redis, HTTP or a terminal. Callers pass a
``ProgressCallback`` that receives :class:`ProgressEvent` values and a
``StopRequest`` the loop polls between iterations; the worker turns events
into throttled Redis writes, the CLI into a tqdm bar.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum
from typing import Any, Callable


class Stage(str, Enum):
    preparing = "preparing"      # reading, normalising, labelling
    training = "training"
    synthesising = "synthesising"
    done = "done"


class StopReason(str, Enum):
    """Why training ended; recorded in results and job records."""

    converged = "converged"            # the novelty criterion said stop
    time_budget = "time_budget"
    max_iterations = "max_iterations"
    canceled = "canceled"


@dataclass(frozen=True)
class ProgressEvent:
    stage: Stage
    iteration: int = 0
    max_iterations: int = 0
    loss: float | None = None          # running mean of the training Chamfer loss
    novelty: float | None = None       # latest novelty score (see selfsample.novelty)
    elapsed: float = 0.0               # seconds since training started
    remaining: float | None = None     # estimated seconds of training left
    stop_reason: StopReason | None = None
    message: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["stage"] = self.stage.value
        d["stop_reason"] = self.stop_reason.value if self.stop_reason else None
        return d


ProgressCallback = Callable[[ProgressEvent], None]
StopRequest = Callable[[], bool]


class JobCanceled(Exception):
    """Raised by the pipeline when the caller's StopRequest asked it to stop."""
