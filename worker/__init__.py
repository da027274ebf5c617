"""Runs consolidation jobs: settings, storage, job records, the RQ queue and job function.

Knows Redis, the storage and the engine; knows nothing of HTTP.
"""
