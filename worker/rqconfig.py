"""``rq worker -c worker.rqconfig``: RQ's settings module, filled from ``SELFSAMPLE_*``.

RQ reads the upper-case names of a config module; deriving them from the
service settings means a worker on another machine is configured by the same
variables as the API, with no second file to keep in step.
"""

from worker.settings import get_settings

_settings = get_settings()

if not _settings.redis_url:
    raise SystemExit("SELFSAMPLE_REDIS_URL is not set: point the worker at the service's Redis")

REDIS_URL = _settings.redis_url
QUEUES = [_settings.queue_name]
