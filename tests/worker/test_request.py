"""JobRequest (worker/request.py): a submission's fields, the engine's and the service's.

``callback_url``: its shape is checked here; which hosts may be called is not
(the deployment's allow-list, checked by the service)."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from selfsample.params import JobParams
from worker.request import JobRequest, stored_params


@pytest.mark.parametrize(
    "url", ["http://127.0.0.1:8080/hook", "https://station-7.lab/jobs/done?site=3", "http://[::1]:9000/"]
)
def test_http_and_https_urls_are_accepted_unchanged(url):
    assert JobRequest(callback_url=url).callback_url == url


@pytest.mark.parametrize(
    "url, reason",
    [
        ("ftp://station/hook", "http:// or https://"),
        ("file:///etc/passwd", "http:// or https://"),
        ("station-7.lab/hook", "http:// or https://"),
        ("http:///hook", "must name a host"),
        ("https://user:pw@station/hook", "credentials"),
        ("http://station:99999/", "not a valid URL"),
        ("http://station/a b", "spaces or control characters"),
        ("http://station/\r\nX-Injected: 1", "spaces or control characters"),
    ],
)
def test_other_urls_are_refused_with_a_reason(url, reason):
    with pytest.raises(ValidationError, match=reason):
        JobRequest(callback_url=url)


def test_every_invalid_field_is_reported_at_once_engine_and_service_alike():
    with pytest.raises(ValidationError) as caught:
        JobRequest.model_validate({"points": "0", "callback_url": "ftp://x/", "label": "x" * 201})
    assert {e["loc"][0] for e in caught.value.errors()} == {"points", "callback_url", "label"}


def test_the_engine_gets_what_was_asked_less_the_service_fields():
    asked = JobRequest(mode="sparse", k=12, label="scan 1", callback_url="https://station.example/done")
    engine = asked.engine_params()
    assert type(engine) is JobParams
    assert engine == JobParams(mode="sparse", k=12)
    assert stored_params(asked.model_dump(mode="json")) == engine
