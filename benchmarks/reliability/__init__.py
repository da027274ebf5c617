"""Reliability benchmarks: the long runs behind ``tests/reliability`` and ``docs/reliability.md``.

* ``python -m benchmarks.reliability.fuzz --seconds 300``: fuzz the PLY/XYZ readers
  (atheris, coverage-guided, when installed) and the upload endpoint.
* ``python -m benchmarks.reliability.load --seconds 30``: status polls and
  event streams against a live stack while jobs train.
* ``python -m benchmarks.reliability.chaos --jobs 5``: kill -9 workers at every
  stage of each job's life and restart Redis, counting what survived.
"""
