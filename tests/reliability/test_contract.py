"""schemathesis against the service's own OpenAPI schema: no 5xx, every answer as documented.

Schemathesis generates requests for every operation from ``/openapi.json``
(valid ones and ones that break the schema on purpose) and runs its checks on
each answer: not a server error, a documented status code, the documented
content type and headers, a body that matches the response schema, an
``Allow`` header that lists the path's methods, and 4xx for broken input.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings

schemathesis = pytest.importorskip("schemathesis", reason="pip install schemathesis (the test extra) to run it")
from schemathesis.core.failures import AcceptedNegativeData, FailureGroup  # noqa: E402

from worker.records import JobState  # noqa: E402

STATES = {s.value for s in JobState}

pytestmark = pytest.mark.slow


def _schema() -> dict:
    """The schema the app serves, built at collection time (no connection is opened for it);
    the calls go to the live server of the ``api`` fixture."""
    from service.app import create_app
    from worker.settings import Settings

    return create_app(Settings(redis_url="redis://127.0.0.1:9/0", api_keys="test-key")).openapi()


schema = schemathesis.openapi.from_dict(_schema())


@schema.parametrize()
# The key is a parameter so that each operation's item gets an id of its own
# (test[GET /v1/jobs][a valid key]): under pytest 9, schemathesis leaves every
# operation the bare test's id, and pytest-xdist, which schedules by id, would
# run one operation of the fourteen.
@pytest.mark.parametrize("key", ["test-key"], ids=["a valid key"])
@settings(
    max_examples=80,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture],
)
def test_every_operation_answers_as_its_schema_says_and_never_with_a_server_error(case, key, api):
    # positive_data_acceptance expects every schema-valid request to succeed, but a
    # schema cannot say "a readable scan" or "p_source <= p_target": those get 422 by design.
    try:
        case.call_and_validate(
            base_url=api.url,
            headers={"X-API-Key": key},
            excluded_checks=[schemathesis.checks.positive_data_acceptance],
        )
    except FailureGroup as group:
        real = [f for f in group.exceptions if not _only_undeclared_query(case, f)]
        if real:
            raise FailureGroup(real, str(group)) from None


def _only_undeclared_query(case, failure) -> bool:
    """An unknown query parameter (``?=0``) is ignored, as HTTP APIs do; schemathesis
    means not to count that as accepting bad data (its negative_data_rejection skips
    cases whose only change is an undeclared parameter) but misses an empty name."""
    declared = {p.name for p in case.operation.query}
    if not isinstance(failure, AcceptedNegativeData) or not case.query:
        return False
    extra = set(case.query) - declared
    valid = all(k in extra or _valid_query(case, k, v) for k, v in case.query.items())
    return bool(extra) and valid


def _valid_query(case, name: str, value) -> bool:
    """The declared parameters of a list request are within their documented bounds."""
    bounds = {"limit": (1, 500), "offset": (0, 10**9)}
    if name in bounds:
        try:
            return bounds[name][0] <= int(value) <= bounds[name][1]
        except (TypeError, ValueError):
            return False
    return name == "state" and all(v in STATES for v in (value if isinstance(value, list) else [value]))
