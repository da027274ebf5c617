"""The training loop: one network per shape, events out, stop request in.

Each iteration draws ``batch_size`` disjoint (source, target) subset pairs
with the balancing of :mod:`selfsample.sampling`, predicts
``source + G(source)`` and takes an Adam step on the Chamfer distance to
the target. A weight average (EMA) of G is what gets evaluated and what
synthesises: it removes most of the step-to-step jitter of the last
iterations, which otherwise lands directly in the output points as noise.

Training ends on the first of: the novelty criterion
(:mod:`selfsample.novelty`), the wall-clock budget, the iteration cap, or
the caller's stop request. Checkpoints hold everything needed to continue
bit-for-bit: weights, EMA, optimiser, both RNG states, the criterion and the
history, so a job moved to another worker resumes where it left off.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.optim.swa_utils import AveragedModel

from selfsample.chamfer import chamfer, plane_chamfer
from selfsample.checkpoints import (
    CHECKPOINT_VERSION,
    StaleCheckpoint,
    read_checkpoint,
    write_checkpoint,
)
from selfsample.events import ProgressCallback, ProgressEvent, Stage, Step, StopReason, StopRequest, training_progress
from selfsample.network import Generator, NetworkSpec
from selfsample.novelty import Evaluation, NoveltyCriterion, Verdict
from selfsample.patches import make_sampler
from selfsample.sampling import Sampler


@dataclass(frozen=True)
class TrainConfig:
    subset_size: int
    batch_size: int
    lr: float
    max_iterations: int
    min_iterations: int
    time_budget: float
    eval_interval: int
    patience: int
    p_target: float
    p_source: float
    seed: int
    target_size: int | None = None  # None: the same as subset_size
    patch_size: int = 0  # points per local patch (selfsample.patches); 0: subsets of the whole cloud
    loss: str = "squared"  # or "plain", "plane": see selfsample.chamfer
    lr_schedule: str = "cosine"  # or "constant"; see lr_factor_at()
    lr_floor: float = 0.02  # the cosine ends at this share of lr
    ema_decay: float = 0.995
    probes: int = 2
    lr_factor: float = 0.3  # the criterion's cut, under the constant schedule only
    lr_drops: int = 2  # plateaus before the stop (each a cut under the constant schedule)
    progress_every: int = 10  # iterations between plain progress events
    autocast: bool | None = None  # None: bf16 on CUDA, off on CPU
    spec: NetworkSpec = field(default_factory=NetworkSpec)


@dataclass
class TrainOutcome:
    model: torch.nn.Module  # the weight average, in eval mode
    stop_reason: StopReason
    iterations: int
    seconds: float
    history: list[dict[str, Any]]
    resumed_from: int | None


def pick_device(name: str) -> torch.device:
    """``auto`` takes CUDA when present; asking for CUDA without one is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' was asked for but no CUDA device is available")
    return torch.device(name)


def warmup_ema(decay: float) -> Callable[[Sequence[torch.Tensor], Sequence[torch.Tensor], torch.Tensor | int], None]:
    """EMA whose decay ramps up as (1 + t) / (10 + t): a plain EMA would
    still be mostly the random initialisation after a few hundred steps."""

    def update(
        ema_params: Sequence[torch.Tensor], params: Sequence[torch.Tensor], num_averaged: torch.Tensor | int
    ) -> None:
        t = float(num_averaged)
        d = min(decay, (1.0 + t) / (10.0 + t))
        for e, p in zip(ema_params, params, strict=True):
            if e.is_floating_point():
                e.lerp_(p, 1.0 - d)
            else:  # BatchNorm's step counters
                e.copy_(p)

    return update


def lr_factor_at(fraction: float, schedule: str, floor: float) -> float:
    """The share of the base learning rate at ``fraction`` of the run (0..1).

    Under a wall-clock budget the run's length is known in advance, so the
    rate can decay to near zero exactly as the budget runs out (cosine):
    large steps early, fine ones while the points settle. A constant rate
    leaves the last weights jittering around the optimum, which the
    weight average only partly removes.
    """
    if schedule == "constant":
        return 1.0
    if schedule != "cosine":
        raise ValueError(f"unknown lr schedule {schedule!r}")
    f = min(max(fraction, 0.0), 1.0)
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * f))


#: ``on_mark(trainer, elapsed)``: called once training time passes each mark.
MarkCallback = Callable[["Trainer", float], None]


#: Points whose nearest neighbours give the mean spacing (a deterministic stride).
SPACING_SAMPLES = 200_000


def mean_spacing(points: np.ndarray, tree: cKDTree | None = None) -> float:
    """Mean distance of a point to its nearest other point; the novelty unit.

    Over at most :data:`SPACING_SAMPLES` points (a mean's relative error of
    about 0.1% there), on ``tree`` when one is already built over ``points``:
    at 5M points a second tree and a query of every point stood for about
    20 s between the labels and training's first step, with no progress."""
    tree = cKDTree(points) if tree is None else tree
    sample = points[:: max(1, -(-len(points) // SPACING_SAMPLES))]
    d, _ = tree.query(sample, k=2, workers=-1)
    return float(max(d[:, 1].mean(), 1e-12))


class Trainer:
    """Trains G on one shape given in the unit frame (see :mod:`selfsample.frame`)."""

    def __init__(
        self,
        points: np.ndarray,
        labels: np.ndarray | None,
        config: TrainConfig,
        device: torch.device,
    ):
        self.cfg = config
        self.device = device
        self.points_np = np.ascontiguousarray(points, dtype=np.float32)
        self.points = torch.from_numpy(self.points_np).to(device)
        self.rng = np.random.default_rng(config.seed)
        torch.manual_seed(config.seed)
        self.tree = cKDTree(self.points_np)
        self.sampler = self._sampler(labels, self.rng)
        self.model = Generator(config.spec).to(device)
        self.ema = AveragedModel(self.model, multi_avg_fn=warmup_ema(config.ema_decay), use_buffers=True)
        # One fused kernel for all parameters (CPU and CUDA) instead of a
        # loop over ~100 tensors: a few ms of each step on two cores.
        self.opt = torch.optim.Adam(self.model.parameters(), lr=config.lr, fused=True)
        self.criterion = NoveltyCriterion(config.patience, config.min_iterations, lr_drops=config.lr_drops)
        self.use_autocast = device.type == "cuda" if config.autocast is None else config.autocast
        # Probes come from their own RNG so they do not depend on how far
        # training got; the training RNG stays untouched by evaluation.
        probe_sampler = self._sampler(labels, np.random.default_rng(config.seed + 1))
        src, tgt = probe_sampler.sample_batch(config.probes)
        self.probe_src = self.points[torch.from_numpy(src).to(device)]
        self.probe_tgt = self.points[torch.from_numpy(tgt).to(device)]
        self.spacing = mean_spacing(self.points_np, self.tree)
        self.prev_probe_out: torch.Tensor | None = None
        self.iteration = 0
        self.elapsed_before = 0.0
        self.history: list[dict[str, Any]] = []
        self.resumed_from: int | None = None
        self.criterion_said_stop = False
        self.lr_scale = 1.0  # the novelty criterion's cuts, multiplied
        self.fraction = 0.0  # share of the budget (time or iterations) used

    def _sampler(self, labels: np.ndarray | None, rng: np.random.Generator) -> Sampler:
        cfg = self.cfg
        return make_sampler(
            self.points_np,
            labels,
            cfg.subset_size,
            cfg.p_target,
            cfg.p_source,
            rng,
            patch_size=cfg.patch_size,
            target_size=cfg.target_size,
            tree=self.tree,
        )

    def loss(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if self.cfg.loss == "plane":
            return plane_chamfer(pred, target)
        return chamfer(pred, target, squared=self.cfg.loss == "squared")

    # ---- one step -------------------------------------------------------
    def step(self) -> float:
        src_idx, tgt_idx = self.sampler.sample_batch(self.cfg.batch_size)
        src = self.points[torch.from_numpy(src_idx).to(self.device)]
        tgt = self.points[torch.from_numpy(tgt_idx).to(self.device)]
        lr = self.cfg.lr * self.lr_scale * lr_factor_at(self.fraction, self.cfg.lr_schedule, self.cfg.lr_floor)
        for group in self.opt.param_groups:
            group["lr"] = lr
        self.model.train()
        self.opt.zero_grad(set_to_none=True)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.use_autocast):
            offsets = self.model(src)
        loss = self.loss(src + offsets.float(), tgt)
        loss.backward()
        self.opt.step()
        self.ema.update_parameters(self.model)
        self.iteration += 1
        return float(loss.detach())

    @torch.no_grad()
    def evaluate(self, train_loss: float) -> Evaluation:
        net = self.ema.module
        net.eval()
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.use_autocast):
            offsets = net(self.probe_src)
        out = self.probe_src + offsets.float()
        probe_loss = float(self.loss(out, self.probe_tgt))
        flat = out.reshape(-1, 3).cpu().numpy()
        dist, _ = self.tree.query(flat, k=1, workers=-1)
        novelty = float(dist.mean() / self.spacing)
        drift = 0.0
        if self.prev_probe_out is not None:
            drift = float((out - self.prev_probe_out).norm(dim=-1).mean() / self.spacing)
        self.prev_probe_out = out
        return Evaluation(self.iteration, train_loss, probe_loss, novelty, drift)

    # ---- the loop -------------------------------------------------------
    def run(
        self,
        on_event: ProgressCallback | None = None,
        should_stop: StopRequest | None = None,
        checkpoint_path: Path | None = None,
        checkpoint_every: int = 200,
        marks: Sequence[float] = (),
        on_mark: MarkCallback | None = None,
    ) -> TrainOutcome:
        """Train until a limit; ``on_mark`` runs as training time passes each
        of ``marks`` (seconds), and the time it takes is not counted (the
        learning curves of ``benchmarks/quality/curve.py`` score snapshots
        this way)."""
        cfg = self.cfg
        emit = on_event or (lambda ev: None)
        if checkpoint_path is not None and Path(checkpoint_path).exists():
            try:
                self.load_checkpoint(Path(checkpoint_path))
            except StaleCheckpoint:
                pass  # an older engine's (a deploy mid-job): train from the start, as with none
        start = time.monotonic()
        pending = sorted(m for m in marks if m > self.elapsed_before)
        losses: list[float] = []
        last = self.history[-1] if self.history else None
        reason: StopReason | None = None
        while (reason := self._limit_reached(should_stop, start)) is None:
            elapsed = self.elapsed_before + time.monotonic() - start
            if pending and elapsed >= pending[0] and on_mark is not None:
                paused = time.monotonic()
                while pending and elapsed >= pending[0]:
                    pending.pop(0)
                    on_mark(self, elapsed)
                start += time.monotonic() - paused
            self.fraction = max(elapsed / cfg.time_budget, self.iteration / cfg.max_iterations)
            losses.append(self.step())
            if self.iteration % cfg.eval_interval == 0:
                last = self._evaluate_and_judge(losses)
                losses.clear()
                if self.criterion_said_stop:
                    reason = StopReason.converged
            if checkpoint_path is not None and self.iteration % checkpoint_every == 0:
                self.save_checkpoint(Path(checkpoint_path), self.elapsed_before + time.monotonic() - start)
            if reason is not None:
                break
            if self.iteration % cfg.progress_every == 0:
                emit(self._event(start, losses, last, None))
        seconds = self.elapsed_before + time.monotonic() - start
        emit(self._event(start, losses, last, reason))
        if checkpoint_path is not None and reason is not StopReason.canceled:
            self.save_checkpoint(Path(checkpoint_path), seconds)
        self.ema.module.eval()
        return TrainOutcome(self.ema.module, reason, self.iteration, seconds, list(self.history), self.resumed_from)

    def _limit_reached(self, should_stop: StopRequest | None, start: float) -> StopReason | None:
        """The first of: the caller's stop request, the iteration cap, the budget."""
        if should_stop is not None and should_stop():
            return StopReason.canceled
        if self.iteration >= self.cfg.max_iterations:
            return StopReason.max_iterations
        if self.elapsed_before + time.monotonic() - start >= self.cfg.time_budget:
            return StopReason.time_budget
        return None

    def _evaluate_and_judge(self, losses: list[float]) -> dict[str, Any]:
        """One novelty evaluation; applies the criterion's verdict."""
        ev = self.evaluate(float(np.mean(losses)))
        self.history.append(ev.to_dict())
        verdict = self.criterion.update(ev)
        if verdict is Verdict.lower_lr and self.cfg.lr_schedule == "constant":
            # Under the cosine schedule the rate already decays to the run's end, and a
            # cut on top of it stalled the rest of the run (sharp case, 300 s: edge F
            # 0.922 at 150 s and 0.920 at the end with the cuts, 0.930 without); the
            # plateau still counts towards the stop.
            self.lr_scale *= self.cfg.lr_factor
        self.criterion_said_stop = verdict is Verdict.stop
        return self.history[-1]

    def _event(
        self, start: float, losses: list[float], last: dict[str, Any] | None, reason: StopReason | None
    ) -> ProgressEvent:
        cfg = self.cfg
        elapsed = self.elapsed_before + time.monotonic() - start
        done_here = max(self.iteration - (self.resumed_from or 0), 1)
        per_iter = (time.monotonic() - start) / done_here  # this attempt's pace (a resume may run elsewhere)
        fraction, remaining = training_progress(self.iteration, cfg.max_iterations, elapsed, cfg.time_budget, per_iter)
        if reason is not None and reason is not StopReason.canceled:
            fraction = 1.0  # converged early: training is done all the same
        loss = float(np.mean(losses)) if losses else (last["loss"] if last else None)
        return ProgressEvent(
            stage=Stage.training,
            iteration=self.iteration,
            max_iterations=cfg.max_iterations,
            loss=loss,
            novelty=last["novelty"] if last else None,
            elapsed=elapsed,
            remaining=0.0 if reason else remaining,
            stop_reason=reason,
            time_budget=cfg.time_budget,
            fraction=fraction,
            step=Step.training,
            step_fraction=fraction,
        )

    # ---- checkpoints ----------------------------------------------------
    def _fingerprint(self) -> dict[str, Any]:
        return {
            "version": CHECKPOINT_VERSION,
            "n_points": int(self.points_np.shape[0]),
            "subset_size": self.cfg.subset_size,
            "target_size": self.cfg.target_size,
            "patch_size": self.cfg.patch_size,
            "seed": self.cfg.seed,
        }

    def save_checkpoint(self, path: Path, elapsed: float) -> None:
        state = {
            "fingerprint": self._fingerprint(),
            "model": self.model.state_dict(),
            "ema": self.ema.state_dict(),
            "opt": self.opt.state_dict(),
            "iteration": self.iteration,
            "elapsed": elapsed,
            "torch_rng": torch.get_rng_state(),
            "np_rng": self.rng.bit_generator.state,
            "criterion": self.criterion.state_dict(),
            "lr_scale": self.lr_scale,
            "history": self.history,
            "prev_probe_out": None if self.prev_probe_out is None else self.prev_probe_out.cpu(),
        }
        write_checkpoint(state, path)

    def load_checkpoint(self, path: Path) -> None:
        state = read_checkpoint(path, self.device, self._fingerprint())
        self.model.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.opt.load_state_dict(state["opt"])
        self.iteration = state["iteration"]
        self.elapsed_before = state["elapsed"]
        torch.set_rng_state(state["torch_rng"])
        self.rng.bit_generator.state = state["np_rng"]
        self.criterion.load_state_dict(state["criterion"])
        cuts = self.criterion.drops_done if self.cfg.lr_schedule == "constant" else 0
        self.lr_scale = state.get("lr_scale", self.cfg.lr_factor**cuts)
        self.history = list(state["history"])
        prev = state["prev_probe_out"]
        self.prev_probe_out = None if prev is None else prev.to(self.device)
        self.resumed_from = self.iteration
