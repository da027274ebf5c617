"""The novelty-based stop criterion.

The paper proposes to stop training when newly synthesised points stop
being novel (its supplement, which is not available); the reference code
trains for a fixed count. This module defines the criterion used here.

Every ``eval_interval`` iterations the trainer feeds ``P`` fixed probe
source subsets S_p through the weight-averaged network and records, in
units of the input's mean nearest-neighbour spacing h:

* ``novelty``  nu_e = mean_i min_j ||y_i - x_j|| / h, how far the
  synthesised points y = S_p + G(S_p) lie from every input point x. It
  starts at 0 (G is initialised to near-zero offsets, so outputs copy the
  input) and grows while G learns to place points where the input has
  none (edges, sparse regions, the surface under the noise).
* ``drift``    delta_e = mean_i ||y_i^e - y_i^(e-1)|| / h, how much the
  synthesised points moved since the previous evaluation (the probes are
  fixed, so points correspond one to one).
* ``probe_loss`` q_e = Chamfer(G(S_p) + S_p, T_p) against fixed probe
  targets drawn with the same balancing as training: how well the new
  points match the target distribution.

An evaluation *improves* when q_e < (1 - rel_tol) * min(q_<e), or when the
novelty moved by more than ``rel_tol`` (relative) since the last
improving evaluation, i.e. the network is still finding new places for
its points. After ``patience`` evaluations in a row without improvement
the criterion says ``lower_lr`` (at most ``lr_drops`` times, which lets
the weights settle into the plateau they found); the next ``patience``
stale evaluations after the last of those stop training with reason
``converged``. Nothing stops before ``min_iterations``. The trainer cuts
the rate on ``lower_lr`` only under the constant schedule: the cosine
schedule already decays it to the run's end, and cuts on top of it were
measured to stall the rest of a budget run (:meth:`selfsample.train.Trainer._evaluate_and_judge`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum
from typing import Any


@dataclass(frozen=True)
class Evaluation:
    iteration: int
    loss: float  # running mean of the training loss since the last evaluation
    probe_loss: float
    novelty: float
    drift: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Verdict(str, Enum):
    keep_going = "keep_going"
    lower_lr = "lower_lr"
    stop = "stop"


class NoveltyCriterion:
    def __init__(
        self,
        patience: int,
        min_iterations: int,
        rel_tol: float = 0.01,
        lr_drops: int = 2,
    ):
        if patience < 1:
            raise ValueError("patience must be at least 1")
        self.patience = patience
        self.min_iterations = min_iterations
        self.rel_tol = rel_tol
        self.lr_drops = lr_drops
        self.best_probe = float("inf")
        self.anchor_novelty: float | None = None
        self.stale = 0
        self.drops_done = 0

    def _improved(self, ev: Evaluation) -> bool:
        better_fit = ev.probe_loss < (1.0 - self.rel_tol) * self.best_probe
        moved = self.anchor_novelty is None or abs(ev.novelty - self.anchor_novelty) > self.rel_tol * max(
            abs(self.anchor_novelty), 1e-6
        )
        return better_fit or moved

    def update(self, ev: Evaluation) -> Verdict:
        if self._improved(ev):
            self.stale = 0
            self.anchor_novelty = ev.novelty
        else:
            self.stale += 1
        self.best_probe = min(self.best_probe, ev.probe_loss)
        if self.stale < self.patience or ev.iteration < self.min_iterations:
            return Verdict.keep_going
        self.stale = 0
        if self.drops_done < self.lr_drops:
            self.drops_done += 1
            return Verdict.lower_lr
        return Verdict.stop

    def state_dict(self) -> dict[str, Any]:
        return {
            "best_probe": self.best_probe,
            "anchor_novelty": self.anchor_novelty,
            "stale": self.stale,
            "drops_done": self.drops_done,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.best_probe = state["best_probe"]
        self.anchor_novelty = state["anchor_novelty"]
        self.stale = state["stale"]
        self.drops_done = state["drops_done"]
