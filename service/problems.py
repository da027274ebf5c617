"""One error shape for every error: RFC 9457 problem details (``application/problem+json``).

A station script, the CLI and the dashboard all read errors the same way:
``detail`` is always one readable string (what to fix, or what went wrong on
the server), ``status`` repeats the HTTP status, ``title`` is its phrase.
Validation errors also carry ``errors``, one entry per bad field with where
it was (``loc``), its name (``field``) and the message (``msg``), so a form
can show each message next to its input; ``detail`` then sums them up.

FastAPI's own 422 puts that list in ``detail``; the handlers here move it to
``errors``, and :func:`document_problems` says so in the OpenAPI schema
(``Problem`` replaces FastAPI's ``HTTPValidationError``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.utils import is_body_allowed_for_status_code
from pydantic import BaseModel, Field
from pydantic.json_schema import SkipJsonSchema
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.security_headers import API_POLICY, REFERRER_POLICY

MEDIA_TYPE = "application/problem+json"
LOCATIONS = ("body", "query", "path", "header", "cookie")
PROBLEM_REF = "#/components/schemas/Problem"


class FieldError(BaseModel):
    """One invalid field of a request."""

    field: str = Field(description="the field's name (dotted for a nested one), e.g. `points`")
    loc: list[str | int] = Field(description="where it is: `body`, `query`, `path` or `header`, then the field")
    msg: str = Field(description="what is wrong with it, for a person")
    type: str = Field(description="a machine-readable kind of error, e.g. `greater_than_equal`")


def _no_default(schema: dict[str, Any]) -> None:
    schema.pop("default", None)


class Problem(BaseModel):
    """An error (RFC 9457 problem details), for every 4xx and 5xx answer."""

    type: str = Field("about:blank", description="`about:blank`: the status code says it all")
    title: str = Field(description="the HTTP status phrase, e.g. `Unprocessable Entity`")
    status: int = Field(description="the HTTP status code")
    detail: str = Field(description="what went wrong and what to do about it, for a person")
    # absent, never null, when there are none
    errors: list[FieldError] | SkipJsonSchema[None] = Field(
        None,
        description="validation errors: one per invalid field (only on a 422)",
        json_schema_extra=_no_default,
    )


def problem(
    status: int,
    detail: str,
    errors: list[FieldError] | None = None,
    headers: Mapping[str, str] | None = None,
) -> JSONResponse:
    """The error response for ``status``; every error of the service is built here."""
    body = Problem(title=_phrase(status), status=status, detail=detail, errors=errors or None)
    response = JSONResponse(body.model_dump(exclude_none=True), status, headers=headers, media_type=MEDIA_TYPE)
    # also on a 500, which leaves before the security-headers middleware sees it
    response.headers.setdefault("X-Content-Type-Options", "nosniff")
    response.headers.setdefault("Referrer-Policy", REFERRER_POLICY)
    response.headers.setdefault("Content-Security-Policy", API_POLICY)
    return response


def _phrase(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


def field_errors(raw: Iterable[dict[str, Any]]) -> list[FieldError]:
    """pydantic's / FastAPI's error dicts (``loc``, ``msg``, ``type``) as :class:`FieldError`."""
    errors = []
    for err in raw:
        loc = [p if isinstance(p, int) else str(p) for p in err.get("loc", ())]
        name = ".".join(str(p) for p in (loc[1:] if loc and loc[0] in LOCATIONS else loc))
        msg = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
        errors.append(
            FieldError(
                field=name or (loc[0] if loc else "request"), loc=loc, msg=msg, type=str(err.get("type", "value_error"))
            )
        )
    return errors


def summary(errors: list[FieldError]) -> str:
    """The field errors as one line: ``points: ...; mode: ...``."""
    return "; ".join(f"{e.field}: {e.msg}" for e in errors) or "the request is not valid"


def _split(detail: Any) -> tuple[str, list[FieldError] | None]:
    """An HTTPException's ``detail`` (a string, or a list of field errors) as text and errors."""
    if isinstance(detail, list) and all(isinstance(e, dict) for e in detail):
        errors = field_errors(detail)
        return summary(errors), errors
    return str(detail), None


async def http_problem(request: Request, exc: StarletteHTTPException) -> Response:
    if not is_body_allowed_for_status_code(exc.status_code):
        return Response(status_code=exc.status_code, headers=exc.headers)
    detail, errors = _split(exc.detail)
    return problem(exc.status_code, detail, errors, headers=exc.headers)


async def validation_problem(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = field_errors(exc.errors())
    return problem(422, summary(errors), errors)


class ProblemApp(FastAPI):
    """FastAPI that answers HTTP and validation errors as problems, and documents
    them so in its OpenAPI schema."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.exception_handler(StarletteHTTPException)(http_problem)
        self.exception_handler(RequestValidationError)(validation_problem)

    def openapi(self) -> dict[str, Any]:
        if not self.openapi_schema:
            self.openapi_schema = document_problems(super().openapi())
        return self.openapi_schema


UNAVAILABLE = "the job database (Redis) or the file storage is unreachable; retry shortly"


def document_problems(schema: dict[str, Any]) -> dict[str, Any]:
    """Every 4xx/5xx response of the schema as a ``Problem`` in ``application/problem+json``.

    Also: the ``/v1`` operations document the 503 of a lost Redis or storage,
    and FastAPI's automatic 422 is dropped where no parameter can fail
    validation (a route with only a free-text ``{job_id}`` never answers it).
    """
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)
    model = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
    components.update(model.pop("$defs", {}))
    components["Problem"] = model
    for path, operations in schema.get("paths", {}).items():
        for operation in operations.values():
            responses = operation.setdefault("responses", {})
            if path.startswith("/v1/"):
                responses.setdefault("503", {"description": UNAVAILABLE})
            if _auto_422(responses.get("422")) and not _can_fail_validation(operation):
                del responses["422"]
            for code, response in responses.items():
                if code[0] in "45" and _is_error_body(response):
                    response["content"] = {MEDIA_TYPE: {"schema": {"$ref": PROBLEM_REF}}}
                    if _auto_422(response):
                        response["description"] = "invalid parameters: each field's message is in `errors`"
    return schema


def _auto_422(response: dict[str, Any] | None) -> bool:
    return response is not None and response.get("description") == "Validation Error"


def _is_error_body(response: dict[str, Any]) -> bool:
    """True unless the route documents a body of its own (``/readyz``'s 503 is a report)."""
    content = response.get("content") or {}
    refs = [c.get("schema", {}).get("$ref", "") for c in content.values()]
    return not content or all(r.endswith("/HTTPValidationError") for r in refs)


def _can_fail_validation(operation: dict[str, Any]) -> bool:
    if "requestBody" in operation:
        return True
    for param in operation.get("parameters", []):
        plain = set(param.get("schema", {})) <= {"type", "title", "description"}
        if not (param.get("in") == "path" and plain and param["schema"].get("type") == "string"):
            return True
    return False
