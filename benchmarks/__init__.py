"""The project's benchmarks, one package per question, each run with ``python -m``:

* ``benchmarks.speed``: training and labelling speed, OpenMP contention;
* ``benchmarks.quality``: consolidation against classical methods on cases
  with a known ground truth (``python -m benchmarks.quality``), learning curves;
* ``benchmarks.reliability``: fuzzing, load and chaos runs behind ``tests/reliability``.

Imports point one way: a benchmark may use ``tests.support`` (the plain
helpers that start a real stack and make test shapes; it imports neither
pytest, a conftest nor ``benchmarks``), never a ``conftest``; tests import
benchmarks only to test them (``tests/benchmarks``, and the CI-sized runs and
hostile corpus of ``tests/reliability``).
"""
