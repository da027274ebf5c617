"""selfsample: the self-sampling consolidation engine (no HTTP, no Redis).

Public surface, read top-down:

* :mod:`selfsample.params`    JobParams, the one model of job options
* :mod:`selfsample.io`        read_scan / write_scan, ScanError
* :mod:`selfsample.pipeline`  consolidate(): labels -> train -> synthesise
* :mod:`selfsample.events`    ProgressEvent, StopReason, JobCanceled
"""

__version__ = "0.1.0"
