"""Job parameters small enough for a test: training ends in seconds on two shared cores."""

TINY_JOB = {
    "mode": "sharp",
    "points": "3000",
    "max_iterations": "12",
    "min_iterations": "0",
    "eval_interval": "4",
    "subset_size": "128",
    "batch_size": "1",
    "time_budget": "120",
    "device": "cpu",
}
"""Job parameters (as form fields) that train for seconds on a 2000-point cloud."""

LONG_JOB = {**TINY_JOB, "max_iterations": "100000", "min_iterations": "100000", "time_budget": "3600"}
"""A job that trains until it is canceled, times out or spends its time budget.

The stop criterion's floor is its ceiling, so novelty never ends it early: a test
that needs a job still running (to cancel it, kill its worker, block a queue or
pass a timeout) must not depend on how soon the criterion would fire on the
machine it runs on.
"""
