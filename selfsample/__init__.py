"""selfsample: the self-sampling consolidation engine (no HTTP, no Redis).

Public surface, read top-down:

* :mod:`selfsample.params`    JobParams, the one model of job options
* :mod:`selfsample.io`        read_scan / write_scan, ScanError (a package: one module per format)
* :mod:`selfsample.pipeline`  consolidate(): labels -> train -> synthesise
* :mod:`selfsample.events`    ProgressEvent, StopReason, JobCanceled
* :mod:`selfsample.cli`       the engine's own commands (consolidate, labels)
"""

import os

# OpenMP threads that spin while they wait collapse when the CPU is shared
# (a worker beside the API, Redis, other workers): a training step is many
# times slower than with passive waiting (docs/figures.md, "Shared CPUs",
# from python -m benchmarks.speed.contention). It must be set before torch
# loads, and every engine entry point imports this package first. An explicit
# setting in the environment wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.2.0"
