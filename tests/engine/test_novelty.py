from selfsample.novelty import Evaluation, NoveltyCriterion, Verdict


def feed(crit: NoveltyCriterion, series: list[tuple[float, float]], every: int = 50) -> list[Verdict]:
    return [
        crit.update(Evaluation(iteration=(i + 1) * every, loss=q, probe_loss=q, novelty=nu, drift=0.0))
        for i, (q, nu) in enumerate(series)
    ]


def test_keeps_going_while_probe_loss_improves():
    crit = NoveltyCriterion(patience=3, min_iterations=0, lr_drops=0)
    verdicts = feed(crit, [(1.0 * 0.9**i, 1.0) for i in range(30)])
    assert set(verdicts) == {Verdict.keep_going}


def test_keeps_going_while_novelty_still_moves_even_if_loss_is_flat():
    crit = NoveltyCriterion(patience=3, min_iterations=0, lr_drops=0)
    verdicts = feed(crit, [(1.0, 1.0 + 0.1 * i) for i in range(30)])
    assert set(verdicts) == {Verdict.keep_going}


def test_stops_on_a_plateau_after_patience_evaluations():
    crit = NoveltyCriterion(patience=4, min_iterations=0, lr_drops=0)
    series = [(1.0 / (i + 1), 0.1 * i) for i in range(5)] + [(0.2, 0.4)] * 10
    verdicts = feed(crit, series)
    first_stop = verdicts.index(Verdict.stop)
    assert first_stop == 5 + 4 - 1  # the 4th stale evaluation after the last gain


def test_never_stops_before_min_iterations():
    crit = NoveltyCriterion(patience=2, min_iterations=1000, lr_drops=0)
    verdicts = feed(crit, [(1.0, 1.0)] * 30, every=50)
    stop_at = (verdicts.index(Verdict.stop) + 1) * 50
    assert stop_at >= 1000


def test_lowers_the_learning_rate_before_stopping():
    crit = NoveltyCriterion(patience=2, min_iterations=0, lr_drops=2)
    verdicts = feed(crit, [(1.0, 1.0)] * 8)
    assert verdicts[:7] == [
        Verdict.keep_going,
        Verdict.keep_going,
        Verdict.lower_lr,
        Verdict.keep_going,
        Verdict.lower_lr,
        Verdict.keep_going,
        Verdict.stop,
    ]


def test_state_round_trips_so_a_resumed_run_decides_the_same():
    a = NoveltyCriterion(patience=3, min_iterations=0)
    series = [(1.0, 1.0), (0.5, 1.2), (0.5, 1.2), (0.5, 1.2)]
    feed(a, series[:2])
    b = NoveltyCriterion(patience=3, min_iterations=0)
    b.load_state_dict(a.state_dict())
    assert feed(a, series[2:]) == feed(b, series[2:])
