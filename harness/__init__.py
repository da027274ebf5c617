"""The test harness: real processes and fixture data for the tests and the benchmarks; never shipped.

A top-level package of its own, neither a test nor a benchmark, so that both
may import it: ``tests/`` (through its ``conftest.py`` fixtures and the test
modules) and ``benchmarks/`` (``benchmarks.reliability`` starts the same stack
for its long runs; ``benchmarks.quality.cube_curve`` reports the tests' own
measures). It is not in the wheel (``[tool.setuptools.packages.find]`` in
pyproject.toml includes only ``selfsample``, ``worker`` and ``service``) nor
in the Docker image (``.dockerignore``); it is importable from the repository
root, where pytest (``pythonpath = ["."]``) and ``python -m benchmarks...`` run.

Plain functions and classes, never fixtures: the fixtures that use them live
in the ``conftest.py`` files. Each module is named for what it holds:

* :mod:`~harness.ports`            free loopback ports
* :mod:`~harness.waiting`          ``wait_until``: poll a condition, fail after a timeout
* :mod:`~harness.redis_server`     redis-server on a free port, throw-away or with AOF
* :mod:`~harness.settings`         fast liveness settings; a subprocess's environment
* :mod:`~harness.workers`          ``rq worker`` subprocesses that can be killed
* :mod:`~harness.api`              the API in a thread or in its own process; ``wait_for_state``
* :mod:`~harness.shapes`           cubes with an exact surface, as arrays and as scan files
* :mod:`~harness.jobs`             ``TINY_JOB``: parameters that train for seconds
* :mod:`~harness.files`            file listings for before/after comparisons
* :mod:`~harness.s3_server`        SeaweedFS as a real S3 server
* :mod:`~harness.webhook_receiver` a real HTTP server that records webhook calls

Imports point one way: this package imports only the project (``selfsample``,
``worker``, ``service``) and its dependencies, never pytest, ``tests`` (a
``conftest`` included) or ``benchmarks``, so a benchmark never loads the test
suite and no import cycle between tests and benchmarks can form. The shipped
packages never import it. pyproject.toml's ``[tool.importlinter]`` contracts
and ``tests/benchmarks/test_layering.py`` hold all of this.
"""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
"""The repository root (what subprocesses need on PYTHONPATH and as cwd)."""
