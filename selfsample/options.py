"""Command-line job options, generated from :class:`selfsample.params.JobParams`.

Every command that takes job parameters (the engine's ``consolidate``, the
station client's ``submit``) builds its flags here, from the same model the
API and the worker validate with, so a flag, a form field and a stored job
parameter always share one name and one rule. The output check and the
one-line error wording live here too, so every command fails alike. This is
engine code (argparse and pydantic only): the service imports it, never the
other way round.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from pydantic import BaseModel, ValidationError

from selfsample.params import JobParams


class CliError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


#: Fields whose flag is not ``--`` + their name: ``--mesh`` names the mesh's file
#: (``consolidate --mesh out.ply``), so the method is ``--mesh-method``.
FLAG_NAMES = {"mesh": "--mesh-method"}


def add_job_options(parser: argparse.ArgumentParser, model: type[BaseModel] = JobParams) -> list[str]:
    """One ``--flag`` per field of ``model`` (``time_budget`` -> ``--time-budget``);
    returns the field names added. ``selfsample submit`` passes the service's
    request model, a JobParams with the service's own fields.

    Every default is None so that only what the user typed reaches the model,
    which then applies its own defaults and validation.
    """
    group = parser.add_argument_group(f"job parameters (see {model.__name__})")
    names = []
    for name, field in model.model_fields.items():
        names.append(name)
        flag = FLAG_NAMES.get(name, "--" + name.replace("_", "-"))
        help_text = (field.description or "").replace("%", "%%")  # argparse formats help with %
        if field.annotation in (bool, bool | None):
            # Paired flags (--x / --no-x): a boolean that is on by default can be turned off.
            group.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, default=None, help=help_text)
            continue
        default = field.default.value if hasattr(field.default, "value") else field.default
        shown = f" (default: {default})" if default is not None else ""
        group.add_argument(flag, dest=name, default=None, metavar=name.upper(), help=help_text + shown)
    return names


def job_params_from_args(args: argparse.Namespace) -> JobParams:
    """JobParams from the parsed flags; raises ValidationError with reasons."""
    given = {name: getattr(args, name) for name in JobParams.model_fields if getattr(args, name, None) is not None}
    return JobParams.model_validate(given)


def describe_validation_error(exc: ValidationError) -> str:
    """'field: reason; field: reason' -- one line a person can act on."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err["loc"]) or "parameters"
        parts.append(f"{where}: {err['msg']}")
    return "; ".join(parts)


def job_params_or_fail(args: argparse.Namespace) -> JobParams:
    """JobParams from the flags, or a CliError naming every bad field."""
    try:
        return job_params_from_args(args)
    except ValidationError as exc:
        raise CliError(f"invalid job parameters: {describe_validation_error(exc)}") from None


def check_writable(path: Path) -> None:
    """Fail before any work when ``path`` cannot be written (a run must not
    train for its whole budget and then lose the result); ``selfsample
    submit`` checks its ``-o`` with it before the upload."""
    folder = path.parent  # Path("o.ply").parent is Path(".")
    if folder.exists() and not folder.is_dir():
        raise CliError(f"cannot write {path}: {folder} is not a folder")
    if not folder.is_dir():
        raise CliError(f"cannot write {path}: folder {folder} does not exist")
    if path.is_dir():
        raise CliError(f"cannot write {path}: it is a folder")
    if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise CliError(f"cannot write {path}: permission denied")
