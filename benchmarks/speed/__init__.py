"""Speed benchmarks: how fast the engine trains and labels, and what a shared CPU does to it.

* ``python -m benchmarks.speed.training``: training iterations per second and
  peak memory per subset size, the engine before issue 10 beside today's
  (``--anchor``: the wall time to stop on ``../shared/data/anchor.xyz``).
* ``python -m benchmarks.speed.labels``: seconds to label 100k and 1M points.
* ``python -m benchmarks.speed.contention``: a training step under each
  OpenMP wait policy, alone or beside busy processes.

The figures are in docs/figures.md, with the commands that made them.
"""
