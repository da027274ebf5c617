"""Write docs/parameters.md from the job parameter model, or check that it is current.

    .venv/bin/python scripts/parameters_doc.py            # (re)write docs/parameters.md
    .venv/bin/python scripts/parameters_doc.py --check    # exit 1, saying why, if docs/parameters.md is stale

Every field of a submission (:class:`worker.request.JobRequest`: the engine's
:class:`selfsample.params.JobParams` and the service's own fields) gets a row: its name, the
CLI flag made from it (:func:`selfsample.options.add_job_options`), its type,
its default, its bounds and its description, all read from the model; the
per-mode defaults are those :meth:`JobParams.resolved` fills in for each mode.
What the model cannot say (defaults that depend on the input, notes beyond a
field's one-line description, the rules its validators apply across fields)
is written here, in ``INPUT_DEFAULTS``, ``NOTES`` and ``RULES``. A field
added to the model with an input-dependent default and no entry here makes
the script fail, naming it.

The output depends only on the model and this file (no dates, no versions,
fields in the model's order), so ``--check`` is a plain comparison.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import types
import typing
from enum import Enum
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a file, scripts/ is sys.path[0]: import the working tree's engine
    sys.path.insert(0, str(REPO))

from annotated_types import Ge, Gt, Le, Lt, MaxLen  # noqa: E402
from pydantic.fields import FieldInfo  # noqa: E402

from selfsample.options import FLAG_NAMES  # noqa: E402
from selfsample.params import (  # noqa: E402
    DEFAULT_MIN_ITERATIONS,
    PATCH_FACTOR,
    JobParams,
    Mode,
    ModeDefaults,
)
from worker.request import SERVICE_FIELDS, JobRequest  # noqa: E402

#: Where the default output stops growing at 4x the input, if this version of the engine has such a cap.
DENSE_OUTPUT: int | None = getattr(sys.modules["selfsample.params"], "DENSE_OUTPUT", None)

OUTPUT = REPO / "docs" / "parameters.md"
COMMAND = ".venv/bin/python scripts/parameters_doc.py"

#: Fields the engine's ``consolidate`` has no flag for (``selfsample/cli.py``); ``submit`` has them all.
SERVICE_ONLY = SERVICE_FIELDS

#: Defaults that are neither in the model nor per mode: they depend on the input or on other fields.
INPUT_DEFAULTS: dict[str, str] = {
    "points": (
        f"4 × the input's points, at most {DENSE_OUTPUT:,} unless the input has more (then its own count)"
        if DENSE_OUTPUT
        else "4 × the input's points"
    ),
    "min_iterations": f"{DEFAULT_MIN_ITERATIONS}, or `max_iterations` if smaller",
    "subset_size": "from the input: 10% of its points, at least 2048 (or half a small input), "
    "at most 2048 on CPU and 8192 on CUDA",
    "target_size": "up to 4 × `subset_size`, and no more than leaves the source its `p_source` share of "
    "positives with `p_target` in the target",
    "patch_size": f"{PATCH_FACTOR:g} × (`subset_size` + `target_size`): about 20,000 on CPU",
    "label": "none",
    "callback_url": "none: no notice",
}

#: What a field's one-line description leaves out (the engine module it lives in, how it interacts).
NOTES: dict[str, str] = {
    "mode": "`sharp` balances subsets by curvature labels, `sparse` by density labels, `denoise` draws random subsets",
    "points": "any size: synthesis runs in chunks",
    "target_size": "targets only feed a kd-tree, so they can be denser than sources; a target size given "
    "explicitly is served first when positives run short",
    "patch_size": "a patch of every point is the whole scan (`selfsample/patches.py`)",
    "p_target": "in sparse mode an empty `p_target` is the positives' share of the surface area, at most 0.9 "
    "(`selfsample.preparation.sparse_target_share`); denoise mode's random subsets use neither share",
    "p_source": "at most `p_target`",
    "patience": "that many evaluations without improvement make a plateau, and the third plateau stops "
    "training (under `lr_schedule: constant` the first two also cut the learning rate)",
    "chamfer": "`plane` takes each output point's distance to the plane of its 8 nearest targets, plus a "
    "tenth of its distance to the nearest one (`selfsample/chamfer.py`)",
    "lr_schedule": "the cosine ends at 2% of the starting rate",
    "post_filter": "the bilateral filter is CGAL's (the paper measures its Table 2 after it); `crease` moves "
    "a point only where the scan itself shows a crease (`selfsample/creases.py`)",
    "edge_weight": "`selfsample/emphasis.py`",
    "synthesis_factor": "with patches, at most a whole patch",
    "even_density": "it synthesises 5 × the points and keeps one per cell of a voxel grid sized to the output "
    "(`selfsample/evenness.py`); asking for it turns the mode's `edge_weight` off",
    "include_input": "without the input's outliers",
    "remove_strays": "also those several noise widths off the input's local surface (not in the paper)",
    "callback_url": "see [webhooks.md](webhooks.md)",
}

#: What the models' validators check (``JobParams._check_fractions``, ``JobRequest._check_callback_url``).
RULES = [
    "`p_source` must not exceed `p_target` (the paper: 0 ≤ p_S ≤ p_T ≤ 1).",
    "`min_iterations` must not exceed `max_iterations`.",
    "`even_density` and an `edge_weight` above 1 both choose which synthesised points to keep: asking for both "
    "is refused. Either one asked for alone turns the mode's default for the other off.",
    "`callback_url` must be an `http://` or `https://` URL that names a host, with a valid port, no spaces or "
    "control characters and no `user:password@`. Which hosts, networks and ports may be called is the "
    "server's setting (`SELFSAMPLE_WEBHOOK_ALLOWED_*`), checked when the job is submitted.",
    "A field the model does not know is refused.",
]

#: Below the per-mode table: where a mode's value is not the whole story.
PER_MODE_NOTE = """\
Sparse mode's `p_target` is a cap: unless given, it is the positives' share
of the surface area, at most that value (and at least `p_source`). Denoise
mode draws random subsets, so its `p_target` and `p_source` are never used.
Each mode's labels, `k` and `p_source` come from the method's reference demos
(sharp: the lamp, with `p_target` 0.6 rather than its 0.85; sparse: the
candle; denoise: the noised camera); learning rates, sizes and the
post-processing were tuned on this project's benchmarks
([method.md](method.md), [figures.md](figures.md))."""

HEADER = f"""\
<!-- Generated by scripts/parameters_doc.py from worker.request.JobRequest; do not edit by hand.
     Change the model (or the script's notes) and run: {COMMAND} -->

# Job parameters

One pydantic model of the engine's options, `selfsample.params.JobParams`, is
shared by the command line (`selfsample consolidate` and `selfsample submit`
flags), the API (form fields of `POST /v1/jobs`) and the worker, so a flag, a
form field and a stored job parameter share one name and one rule. A
submission adds the service's own fields, `label` and `callback_url`
(`worker.request.JobRequest`); the engine never sees them. A field left empty takes
the default below; where that depends on the mode, `JobParams.resolved()`
fills in the mode's value, and the job record keeps `null` for what the
client left to the mode.

Every field is a flag named after it (`time_budget`: `--time-budget`); every
boolean has a pair (`--remove-strays` / `--no-remove-strays`). `label` and
`callback_url` are flags of `selfsample submit` only.
A value out of bounds is a 422 at the API (each field named in `errors`) and
one line with exit status 2 on the command line.
"""


def number(value: float | int) -> str:
    """1.0 -> '1', 2e-3 -> '0.002', 20000000 -> '20,000,000'."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    return f"{value:,}" if isinstance(value, int) else f"{value:g}"


def literal(value: Any) -> str:
    """A value as a client writes it: enum members by value, booleans as JSON."""
    if isinstance(value, Enum):
        value = value.value
    if isinstance(value, bool):
        return "`true`" if value else "`false`"
    if isinstance(value, int | float):
        return f"`{number(value)}`"
    return f"`{value}`"


def choices(values: list[Any]) -> str:
    shown = [literal(v) for v in values]
    return ", ".join(shown[:-1]) + " or " + shown[-1] if len(shown) > 1 else shown[0]


def type_of(annotation: Any) -> str:
    """The field's type in words, without the None that only means 'empty: the default'."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        kinds = [type_of(a) for a in typing.get_args(annotation) if a is not type(None)]
        return " or ".join(kinds)
    if typing.get_origin(annotation) is typing.Literal:
        return "one of " + choices(list(typing.get_args(annotation)))
    if isinstance(annotation, type) and issubclass(annotation, Enum):
        return "one of " + choices(list(annotation))
    names = {bool: "boolean", int: "integer", float: "number", str: "text"}
    if annotation not in names:
        raise SystemExit(f"parameters_doc: no name for the type {annotation!r}; add it to type_of()")
    return names[annotation]


def bounds(field: FieldInfo) -> str:
    """The field's constraints (ge/gt/le/lt/max_length) in words."""
    low = high = ""
    for rule in field.metadata:
        if isinstance(rule, Ge):
            low = f"at least {number(rule.ge)}"
        elif isinstance(rule, Gt):
            low = f"above {number(rule.gt)}"
        elif isinstance(rule, Le):
            high = f"at most {number(rule.le)}"
        elif isinstance(rule, Lt):
            high = f"below {number(rule.lt)}"
        elif isinstance(rule, MaxLen):
            high = f"at most {number(rule.max_length)} characters"
    if low.startswith("at least ") and high.startswith("at most ") and not high.endswith("characters"):
        return f"{low.removeprefix('at least ')} to {high.removeprefix('at most ')}"
    return ", ".join(part for part in (low, high) if part) or "—"


def per_mode(name: str) -> str:
    """The value an empty field takes in each mode, as JobParams.resolved() fills it in."""
    values = [(mode.value, getattr(JobParams(mode=mode).resolved(), name)) for mode in Mode]
    if len({v for _, v in values}) == 1:
        return f"{literal(values[0][1])} (every mode)"
    return ", ".join(f"{mode} {literal(v)}" for mode, v in values)


def default_of(name: str, field: FieldInfo) -> str:
    if field.default is not None:
        return literal(field.default)
    if name in ModeDefaults.model_fields:
        return per_mode(name)
    if name in INPUT_DEFAULTS:
        return INPUT_DEFAULTS[name]
    raise SystemExit(
        f"parameters_doc: JobParams.{name} defaults to None and is not per mode; "
        "say what an empty value means in INPUT_DEFAULTS in scripts/parameters_doc.py"
    )


def flag_of(name: str, field: FieldInfo) -> str:
    flag = FLAG_NAMES.get(name, "--" + name.replace("_", "-"))
    shown = f"`{flag}` / `--no-{flag[2:]}`" if field.annotation in (bool, bool | None) else f"`{flag}`"
    return shown + (" (submit)" if name in SERVICE_ONLY else "")


def cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render() -> str:
    """The whole of docs/parameters.md."""
    unknown = (set(NOTES) | set(INPUT_DEFAULTS) | SERVICE_ONLY) - set(JobRequest.model_fields)
    if unknown:
        raise SystemExit(f"parameters_doc: notes for fields JobRequest does not have: {', '.join(sorted(unknown))}")
    lines = [HEADER, "## Fields", ""]
    lines += ["| field | flag | type | default | allowed | meaning |", "|---|---|---|---|---|---|"]
    for name, field in JobRequest.model_fields.items():
        meaning = "; ".join(part for part in (field.description, NOTES.get(name)) if part)
        row = [f"`{name}`", flag_of(name, field), type_of(field.annotation), default_of(name, field)]
        row += [bounds(field), meaning]
        lines.append("| " + " | ".join(cell(c) for c in row) + " |")
    modes = list(Mode)
    lines += ["", "## Defaults per mode", ""]
    lines += [
        "What an empty field becomes in each mode (`selfsample.params.MODE_DEFAULTS`, as",
        "`JobParams.resolved()` applies them):",
        "",
    ]
    lines += ["| field | " + " | ".join(m.value for m in modes) + " |", "|---|" + "---|" * len(modes)]
    resolved = {m: JobParams(mode=m).resolved() for m in modes}
    for name in JobParams.model_fields:
        if name in ModeDefaults.model_fields:
            lines.append(f"| `{name}` | " + " | ".join(literal(getattr(resolved[m], name)) for m in modes) + " |")
    lines += ["", PER_MODE_NOTE, "", "## Rules across fields", ""]
    lines += [f"- {rule}" for rule in RULES]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/parameters_doc.py", description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="only check that the file is current (exit 1 if not)")
    parser.add_argument("--output", type=Path, default=OUTPUT, help="the file to write or check (%(default)s)")
    args = parser.parse_args(argv)
    text = render()
    shown = args.output.relative_to(REPO) if args.output.is_relative_to(REPO) else args.output
    if not args.check:
        args.output.write_text(text, encoding="utf-8")
        print(f"wrote {shown}")
        return 0
    current = args.output.read_text(encoding="utf-8") if args.output.is_file() else None
    if current == text:
        return 0
    why = "does not exist" if current is None else "is stale: it differs from what worker.request.JobRequest makes"
    print(f"{shown} {why}. Run `{COMMAND}` and commit the result.", file=sys.stderr)
    if current is not None:
        diff = difflib.unified_diff(
            current.splitlines(), text.splitlines(), f"{shown} (as it is)", f"{shown} (from JobRequest)", lineterm=""
        )
        sys.stderr.write("\n".join(list(diff)[:60]) + "\n")
    return 1


if __name__ == "__main__":
    sys.exit(main())
