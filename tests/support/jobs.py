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
