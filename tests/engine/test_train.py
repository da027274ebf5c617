"""The training loop: stop reasons, events, checkpoints and exact resume."""

import os
import pickle

import numpy as np
import pytest
import torch

from harness.shapes import cube_surface
from selfsample.checkpoints import CHECKPOINT_VERSION, UnsafeCheckpoint
from selfsample.events import Stage, StopReason
from selfsample.train import TrainConfig, Trainer, pick_device
from tests.engine.figures import check


def config(**over) -> TrainConfig:
    base = dict(
        subset_size=256,
        batch_size=2,
        lr=2e-3,
        max_iterations=20,
        min_iterations=0,
        time_budget=1e9,
        eval_interval=5,
        patience=50,
        p_target=0.85,
        p_source=0.2,
        seed=3,
    )
    base.update(over)
    return TrainConfig(**base)


def make(cfg: TrainConfig, shape_seed: int = 1) -> Trainer:
    pts = cube_surface(1200, noise=0.01, seed=shape_seed) / np.sqrt(3)
    labels = np.zeros(len(pts), dtype=bool)
    labels[::3] = True
    return Trainer(pts, labels, cfg, torch.device("cpu"))


def weights(t: Trainer) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in t.ema.module.parameters()])


def test_stops_at_max_iterations_and_reports_events_in_order():
    events = []
    out = make(config(max_iterations=12)).run(on_event=events.append)
    assert out.stop_reason is StopReason.max_iterations
    assert out.iterations == 12
    iters = [e.iteration for e in events]
    assert iters == sorted(iters) and iters[-1] == 12
    assert all(e.stage is Stage.training for e in events)
    assert events[-1].stop_reason is StopReason.max_iterations
    assert len(out.history) == 2 and out.history[-1]["iteration"] == 10


def test_stops_when_the_caller_asks():
    calls = {"n": 0}

    def should_stop() -> bool:
        calls["n"] += 1
        return calls["n"] > 4

    out = make(config(max_iterations=1000)).run(should_stop=should_stop)
    assert out.stop_reason is StopReason.canceled
    assert out.iterations == 4


def test_stops_at_the_time_budget():
    out = make(config(max_iterations=10**6, time_budget=1.0)).run()
    assert out.stop_reason is StopReason.time_budget
    assert 1.0 <= out.seconds < 5.0


def test_training_is_reproducible_with_the_same_seed():
    a, b = make(config()), make(config())
    a.run(), b.run()
    assert torch.equal(weights(a), weights(b))


def test_resume_from_a_checkpoint_continues_exactly_where_it_left_off(tmp_path):
    straight = make(config(max_iterations=20))
    straight.run()

    ckpt = tmp_path / "run.ckpt"
    first = make(config(max_iterations=20))  # the same job, killed after iteration 10
    first.run(checkpoint_path=ckpt, checkpoint_every=5, should_stop=lambda: first.iteration >= 10)
    second = make(config(max_iterations=20))
    out = second.run(checkpoint_path=ckpt, checkpoint_every=5)

    assert out.resumed_from == 10
    assert out.iterations == 20
    assert torch.equal(weights(straight), weights(second))
    assert [h["iteration"] for h in out.history] == [5, 10, 15, 20]


def test_a_checkpoint_of_another_input_is_refused(tmp_path):
    ckpt = tmp_path / "run.ckpt"
    make(config(max_iterations=5)).run(checkpoint_path=ckpt, checkpoint_every=5)
    other = Trainer(cube_surface(900, seed=2), None, config(max_iterations=5), torch.device("cpu"))
    with pytest.raises(ValueError, match="another input"):
        other.run(checkpoint_path=ckpt)


def test_a_checkpoint_of_an_older_engine_version_is_ignored_and_training_starts_over(tmp_path):
    ckpt = tmp_path / "run.ckpt"
    make(config(max_iterations=5)).run(checkpoint_path=ckpt, checkpoint_every=5)
    state = torch.load(ckpt, weights_only=True)  # a checkpoint is plain tensors and values
    state["fingerprint"]["version"] = CHECKPOINT_VERSION - 1
    state["model"] = {}  # an older network's weights would not load either
    torch.save(state, ckpt)

    out = make(config(max_iterations=5)).run(checkpoint_path=ckpt, checkpoint_every=5)
    assert out.resumed_from is None
    assert out.iterations == 5


class RunsCode:
    """What an attacker with write access to the object store would plant: unpickling it runs a command."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("writer", ["torch.save", "pickle.dump"])
def test_a_checkpoint_that_would_run_code_is_refused_and_nothing_runs(tmp_path, writer):
    ckpt, marker = tmp_path / "run.ckpt", tmp_path / "ran"
    make(config(max_iterations=5)).run(checkpoint_path=ckpt, checkpoint_every=5)
    state = torch.load(ckpt, weights_only=True)
    state["history"] = [RunsCode(marker)]  # next to a valid fingerprint and weights
    if writer == "torch.save":
        torch.save(state, ckpt)
    else:
        ckpt.write_bytes(pickle.dumps(state, protocol=2))

    with pytest.raises(UnsafeCheckpoint, match="checkpoint was refused: it holds objects other than tensors"):
        make(config(max_iterations=5)).run(checkpoint_path=ckpt, checkpoint_every=5)
    assert not marker.exists(), "the planted command ran"
    if writer == "torch.save":  # the control: loading it the old way runs the command
        torch.load(ckpt, weights_only=False)
    else:
        pickle.loads(ckpt.read_bytes())
    assert marker.exists()


def test_asking_for_cuda_without_one_is_a_clear_error():
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(RuntimeError, match="no CUDA device"):
        pick_device("cuda")
    assert pick_device("auto").type == "cpu"


# A run that cannot improve (a vanishing learning rate), on small and cheap subsets.
STALLED = dict(subset_size=64, lr=1e-12, patience=2, eval_interval=5, min_iterations=40, max_iterations=2000)


def test_the_novelty_criterion_ends_a_run_that_has_stopped_improving(seed_of):
    """With a vanishing learning rate nothing changes: the run must end as
    converged soon after min_iterations, long before max_iterations."""
    out = make(config(**STALLED, seed=seed_of(3)), shape_seed=seed_of(1)).run()
    assert out.stop_reason is StopReason.converged
    assert out.iterations >= 40
    # suite 110; worst of 10 seeds x 1 and 2 threads 295
    check("iterations to converge (max_iterations 2000)", out.iterations, "<", 400)
    assert out.history[-1]["iteration"] == out.iterations


@pytest.mark.parametrize("schedule, scale", [("constant", 0.3**2), ("cosine", 1.0)])
def test_the_criterions_plateaus_cut_the_rate_only_under_the_constant_schedule(schedule, scale, seed_of):
    """The cosine schedule decays the rate itself; the plateaus still lead to the stop."""
    trainer = make(config(**STALLED, lr_schedule=schedule, seed=seed_of(3)), shape_seed=seed_of(1))
    out = trainer.run()
    assert out.stop_reason is StopReason.converged
    assert trainer.criterion.drops_done == 2
    assert trainer.lr_scale == pytest.approx(scale)


def test_cosine_schedule_decays_from_the_full_rate_to_the_floor():
    from selfsample.train import lr_factor_at

    assert lr_factor_at(0.0, "cosine", 0.02) == pytest.approx(1.0)
    assert lr_factor_at(0.5, "cosine", 0.02) == pytest.approx(0.51)
    assert lr_factor_at(1.0, "cosine", 0.02) == pytest.approx(0.02)
    assert lr_factor_at(2.0, "cosine", 0.02) == pytest.approx(0.02)
    assert lr_factor_at(0.7, "constant", 0.02) == 1.0
    with pytest.raises(ValueError):
        lr_factor_at(0.1, "step", 0.02)


def test_the_learning_rate_follows_the_iteration_share_of_the_run():
    trainer = make(config(max_iterations=20, lr_schedule="cosine"))
    seen = []
    trainer.run(
        on_event=lambda ev: seen.append(trainer.opt.param_groups[0]["lr"]),
    )
    lr = trainer.opt.param_groups[0]["lr"]
    assert lr < 0.05 * 2e-3  # the last step ran near the floor
    assert seen == sorted(seen, reverse=True)


def test_constant_schedule_keeps_the_rate():
    trainer = make(config(max_iterations=10, lr_schedule="constant"))
    trainer.run()
    assert trainer.opt.param_groups[0]["lr"] == pytest.approx(2e-3)


def test_marks_call_back_in_order_and_their_time_is_not_counted():
    import time as _time

    calls = []

    def slow_snapshot(trainer, elapsed):
        calls.append((trainer.iteration, elapsed))
        _time.sleep(1.0)

    trainer = make(config(max_iterations=10**6, time_budget=1.5, progress_every=10**6))
    out = trainer.run(marks=[0.5, 1.0], on_mark=slow_snapshot)
    assert [round(e, 1) >= m for (_, e), m in zip(calls, [0.5, 1.0], strict=False)] == [True, True]
    assert calls[0][0] < calls[1][0] < out.iterations
    assert out.stop_reason is StopReason.time_budget
    assert 1.5 <= out.seconds < 2.3  # the two 1 s snapshots are not in it


def test_events_report_the_share_of_the_time_budget_when_time_ends_the_run():
    """A run cut by its budget long before its iteration cap reads by time, not by iterations."""
    events = []
    out = make(config(max_iterations=10**6, time_budget=1.5, progress_every=2)).run(on_event=events.append)
    assert out.stop_reason is StopReason.time_budget
    running = [e for e in events if e.stop_reason is None]
    late = [e for e in running if 0.5 < e.elapsed < 1.5]
    assert late, [e.elapsed for e in running]
    for e in late:
        assert e.iteration / e.max_iterations < 0.01
        assert e.fraction == pytest.approx(e.elapsed / 1.5)
        assert e.remaining == pytest.approx(1.5 - e.elapsed)
    fractions = [e.fraction for e in running]
    assert fractions == sorted(fractions)
    assert events[-1].fraction == 1.0 and events[-1].remaining == 0.0 and events[-1].time_budget == 1.5
