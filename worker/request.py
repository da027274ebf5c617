"""JobRequest: what a client submits, the engine's JobParams plus the service's own fields.

A job's ``label`` (shown in job lists) and ``callback_url`` (where its
completion notice goes) mean nothing to the engine, so they are not in
:class:`selfsample.params.JobParams`. A submission carries all fields flat,
as one form (the API's multipart fields, ``selfsample submit``'s flags);
this model validates that form in one pass, so every invalid field is
reported at once, and :meth:`JobRequest.engine_params` hands the engine
only what is its own.

The job record keeps the request as submitted (``params``, what clients see)
and the engine's part with the mode's defaults filled in (``resolved_params``,
what the worker runs).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any
from urllib.parse import urlsplit

from pydantic import Field, field_validator

from selfsample.params import JobParams

SERVICE_FIELDS = frozenset({"label", "callback_url"})
"""The fields that are the service's, not the engine's."""


class JobRequest(JobParams):
    """One submission: every JobParams field, a label and a webhook URL."""

    label: str | None = Field(None, max_length=200, description="free text shown in job lists")
    callback_url: str | None = Field(
        None,
        max_length=2000,
        description="http(s) URL the service POSTs a signed JSON notice to when the job ends "
        "(the engine ignores it; the server must allow its host)",
    )

    @field_validator("callback_url")
    @classmethod
    def _check_callback_url(cls, value: str | None) -> str | None:
        """Only the URL's shape: which hosts may be called is the deployment's
        choice (``SELFSAMPLE_WEBHOOK_ALLOWED_HOSTS``), checked where the settings are."""
        if value is None:
            return None
        if any(c.isspace() or not c.isprintable() for c in value):
            raise ValueError("callback_url must not contain spaces or control characters")
        try:
            parts = urlsplit(value)
            parts.port  # noqa: B018 -- raises ValueError for a port that is not a number in range
        except ValueError as exc:
            raise ValueError(f"callback_url is not a valid URL ({exc})") from None
        if parts.scheme.lower() not in ("http", "https"):
            raise ValueError("callback_url must be an http:// or https:// URL")
        if not parts.hostname:
            raise ValueError("callback_url must name a host")
        if parts.username is not None or parts.password is not None:
            raise ValueError("callback_url must not carry credentials (user:password@); deliveries are signed instead")
        return value

    def engine_params(self) -> JobParams:
        """The engine's part of the request."""
        return stored_params(self.model_dump())


def stored_params(stored: Mapping[str, Any]) -> JobParams:
    """The engine's parameters from a job record's stored ones (which may hold the
    service's fields: ``params`` does, as submitted)."""
    return JobParams.model_validate({k: v for k, v in stored.items() if k not in SERVICE_FIELDS})
