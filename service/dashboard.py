"""The operators' dashboard: static files, the page at ``/``, and its parameter form.

The dashboard is plain ES modules and vendored three.js served from
``service/static`` by the API process itself, so it works on a site network
with no internet and needs no build step. It talks to the same ``/v1`` API
a station uses, with the same API key. Its page carries a strict
Content-Security-Policy (:mod:`service.security_headers`): scripts and styles
from this server only, and no inline code but the import map.

The submit form is generated from :func:`param_fields`, which reads the
:class:`~worker.request.JobRequest` model the API validates with: a new
engine option appears in the form without a dashboard change, and the
defaults and one-line help shown are the model's own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel
from starlette.types import Scope

from selfsample.params import MODE_DEFAULTS, ModeDefaults
from service.security_headers import page_policy
from worker.request import JobRequest

STATIC_DIR = Path(__file__).parent / "static"

# Shown above the fold; the rest sit under "Advanced parameters".
BASIC_FIELDS = ("mode", "points", "time_budget", "max_iterations", "label")

# What an empty field means, for the fields whose default depends on the input.
AUTO_TEXT = {
    "points": "4x the input (at most 1M, at least the input)",
    "subset_size": "from the input size",
    "label": "none",
    "callback_url": "none",
}


class RevalidatedStaticFiles(StaticFiles):
    """Static files the browser must revalidate (a cheap 304 by ETag) before each use.

    Without it a browser may keep an old module for hours by heuristic
    freshness, and after an upgrade mix old and new dashboard modules.
    """

    async def get_response(self, path: str, scope: Scope) -> Response:
        response = await super().get_response(path, scope)
        response.headers.setdefault("Cache-Control", "no-cache")
        return response


class ParamField(BaseModel):
    """One job parameter as the form shows it."""

    name: str
    title: str
    type: str  # integer | number | boolean | string
    enum: list[str] | None = None
    default: Any = None
    minimum: float | None = None
    maximum: float | None = None
    exclusiveMinimum: float | None = None
    exclusiveMaximum: float | None = None
    maxLength: int | None = None
    description: str = ""
    mode_defaults: dict[str, Any] | None = None
    auto_text: str | None = None


class ParamForm(BaseModel):
    """The submit form's fields, in the model's order."""

    fields: list[ParamField]
    basic: list[str]


def _plain_type(prop: dict[str, Any], defs: dict[str, Any]) -> tuple[str, list[str] | None, dict[str, Any]]:
    """The JSON-schema type of a property, seeing through ``anyOf [X, null]`` and ``$ref``."""
    options = prop.get("anyOf") or [prop]
    for opt in options:
        if "$ref" in opt:
            opt = defs[opt["$ref"].rsplit("/", 1)[-1]]
        if opt.get("type") == "null":
            continue
        if "enum" in opt:
            return "string", [str(v) for v in opt["enum"]], opt
        if "const" in opt:
            return "string", [str(opt["const"])], opt
        return opt.get("type", "string"), None, opt
    return "string", None, prop


def param_fields() -> ParamForm:
    """Describe :class:`JobRequest` for the form (its JSON schema, flattened)."""
    schema = JobRequest.model_json_schema()
    defs = schema.get("$defs", {})
    fields = []
    for name, prop in schema["properties"].items():
        kind, enum, inner = _plain_type(prop, defs)
        mode_defaults = None
        if name in ModeDefaults.model_fields:
            mode_defaults = {m.value: getattr(d, name) for m, d in MODE_DEFAULTS.items()}
        fields.append(
            ParamField(
                name=name,
                title=name.replace("_", " "),
                type=kind,
                enum=enum,
                default=prop.get("default"),
                minimum=inner.get("minimum"),
                maximum=inner.get("maximum"),
                exclusiveMinimum=inner.get("exclusiveMinimum"),
                exclusiveMaximum=inner.get("exclusiveMaximum"),
                maxLength=inner.get("maxLength"),
                description=prop.get("description", ""),
                mode_defaults=mode_defaults,
                auto_text=AUTO_TEXT.get(name),
            )
        )
    return ParamForm(fields=fields, basic=[n for n in BASIC_FIELDS if n in schema["properties"]])


def mount_dashboard(app: FastAPI) -> None:
    """Serve the dashboard from ``app``: ``/``, ``/static/*`` and ``/dashboard/params.json``."""
    form = param_fields()

    @app.get("/dashboard/params.json", response_model=ParamForm, tags=["dashboard"])
    def dashboard_params() -> ParamForm:
        """The job parameters with defaults, limits and help, for the submit form."""
        return form

    # scripts only from here, plus the page's inline import map (by its hash)
    csp = page_policy((STATIC_DIR / "index.html").read_text(encoding="utf-8"))

    @app.get("/", include_in_schema=False)
    def dashboard_page() -> FileResponse:
        # no-cache: a new release's page (and so its module URLs) is picked up at once
        return FileResponse(
            STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache", "Content-Security-Policy": csp}
        )

    app.mount("/static", RevalidatedStaticFiles(directory=STATIC_DIR), name="static")
