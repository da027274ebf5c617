"""The project's benchmarks, one package per question, each run with ``python -m``:

* ``benchmarks.speed``: training and labelling speed, OpenMP contention;
* ``benchmarks.quality``: consolidation against classical methods on cases
  with a known ground truth (``python -m benchmarks.quality``), learning curves;
* ``benchmarks.reliability``: fuzzing, load and chaos runs behind ``tests/reliability``.

Imports point one way: a benchmark may use ``harness`` (the top-level
package of plain helpers that start a real stack and make test shapes; it
imports neither pytest, ``tests`` nor ``benchmarks``), never ``tests`` (a
``conftest`` included; an import-linter contract holds this); tests import
benchmarks only to test them (``tests/benchmarks``, and the CI-sized runs and
hostile corpus of ``tests/reliability``).
"""
