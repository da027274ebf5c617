"""The API's routers: ``jobs`` (the /v1 resource) and ``health`` (probes, metrics, limits)."""
