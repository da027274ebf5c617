"""What the tests and the benchmarks share: a real stack on loopback, fast settings, tiny jobs, test shapes.

Plain functions and classes, never fixtures: the fixtures that use them live
in the ``conftest.py`` files. Each module is named for what it holds:

* :mod:`~tests.support.ports`           free loopback ports
* :mod:`~tests.support.waiting`         ``wait_until``: poll a condition, fail after a timeout
* :mod:`~tests.support.redis_server`    redis-server on a free port, throw-away or with AOF
* :mod:`~tests.support.settings`        fast liveness settings; a subprocess's environment
* :mod:`~tests.support.workers`         ``rq worker`` subprocesses that can be killed
* :mod:`~tests.support.api`             the API in a thread or in its own process; ``wait_for_state``
* :mod:`~tests.support.shapes`          cubes with an exact surface, as arrays and as scan files
* :mod:`~tests.support.jobs`            ``TINY_JOB``: parameters that train for seconds
* :mod:`~tests.support.files`           file listings for before/after comparisons
* :mod:`~tests.support.s3_server`       SeaweedFS as a real S3 server
* :mod:`~tests.support.webhook_receiver` a real HTTP server that records webhook calls

Why a package of its own: ``benchmarks/reliability`` starts the same stack
for its long runs. Both import from here, and this package imports only the
project (``selfsample``, ``worker``, ``service``) and its dependencies, never
pytest, a ``conftest`` or ``benchmarks``, so a benchmark never loads the test
suite and no import cycle between tests and benchmarks can form.
"""

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
"""The repository root (what subprocesses need on PYTHONPATH and as cwd)."""
