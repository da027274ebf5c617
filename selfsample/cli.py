"""The ``selfsample`` command line: consolidate, labels, serve, submit, gc.

``consolidate`` and ``labels`` run the engine in-process. ``serve``,
``submit`` and ``gc`` belong to the service and are imported only when asked
for, so the engine never depends on HTTP or Redis.

Job options are generated from :class:`selfsample.params.JobParams`, the
same model the API and the worker validate with, so a flag, a form field
and a stored job parameter always share one name and one rule.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from pydantic import ValidationError

from selfsample.params import JobParams

def add_job_options(parser: argparse.ArgumentParser, exclude: frozenset[str] = frozenset()) -> list[str]:
    """One ``--flag`` per JobParams field (``time_budget`` -> ``--time-budget``);
    returns the field names added. ``selfsample submit`` uses it too.

    Every default is None so that only what the user typed reaches the model,
    which then applies its own defaults and validation.
    """
    group = parser.add_argument_group("job parameters (see JobParams)")
    names = []
    for name, field in JobParams.model_fields.items():
        if name in exclude:
            continue
        names.append(name)
        flag = "--" + name.replace("_", "-")
        help_text = (field.description or "").replace("%", "%%")   # argparse formats help with %
        if field.annotation in (bool, bool | None):
            # Paired flags (--x / --no-x): a boolean that is on by default can be turned off.
            group.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, default=None,
                               help=help_text)
            continue
        default = field.default.value if hasattr(field.default, "value") else field.default
        shown = f" (default: {default})" if default is not None else ""
        group.add_argument(flag, dest=name, default=None, metavar=name.upper(), help=help_text + shown)
    return names


def job_params_from_args(args: argparse.Namespace) -> JobParams:
    """JobParams from the parsed flags; raises ValidationError with reasons."""
    given = {
        name: getattr(args, name)
        for name in JobParams.model_fields
        if getattr(args, name, None) is not None
    }
    return JobParams.model_validate(given)


def describe_validation_error(exc: ValidationError) -> str:
    """'field: reason; field: reason' -- one line a person can act on."""
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err["loc"]) or "parameters"
        parts.append(f"{where}: {err['msg']}")
    return "; ".join(parts)


class CliError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


# ---- consolidate ---------------------------------------------------------
def _progress_bar(total: int):
    from tqdm import tqdm

    # tqdm's own ETA would assume every iteration up to max_iterations runs;
    # the engine's estimate also knows the time budget, so show that.
    bar = tqdm(total=total, unit="it", dynamic_ncols=True, file=sys.stderr,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}, {rate_fmt}{postfix}]")

    def on_event(ev) -> None:
        if ev.stage.value == "training":
            bar.total = ev.max_iterations
            bar.n = ev.iteration
            post: dict[str, Any] = {}
            if ev.loss is not None:
                post["loss"] = f"{ev.loss:.2e}"
            if ev.novelty is not None:
                post["novelty"] = f"{ev.novelty:.3f}"
            if ev.remaining is not None:
                post["left"] = f"{ev.remaining:.0f}s"
            bar.set_postfix(post, refresh=False)
            bar.refresh()
        elif ev.stage.value == "synthesising":
            bar.set_description("synthesising")
            bar.refresh()

    return bar, on_event


def _stop_on_sigint() -> "callable":
    """First Ctrl-C asks the engine to stop (no output is written); a
    second one interrupts at once."""
    requested = {"stop": False}

    def handler(signum, frame):
        if requested["stop"]:
            raise KeyboardInterrupt
        requested["stop"] = True

    signal.signal(signal.SIGINT, handler)
    return lambda: requested["stop"]


def cmd_consolidate(args: argparse.Namespace) -> int:
    from selfsample.events import JobCanceled
    from selfsample.io import read_scan, scan_format, write_scan
    from selfsample.pipeline import consolidate

    params = _params_or_fail(args)
    scan_format(args.output)                         # unknown extension: fail before training
    check_writable(Path(args.output))                # so does a folder that is missing or read-only
    cloud = read_scan(args.input)
    bar, on_event = _progress_bar(params.max_iterations)
    started = time.monotonic()
    try:
        result = consolidate(cloud, params, on_event=on_event, should_stop=_stop_on_sigint())
    except JobCanceled:
        bar.close()
        print("selfsample: canceled; no output written", file=sys.stderr)
        return 130
    bar.close()
    write_scan(args.output, result.points, result.normals, ascii=args.ascii)
    print(
        f"stop reason: {result.stop_reason.value}; iterations: {result.iterations}; "
        f"training: {result.train_seconds:.1f} s; total: {time.monotonic() - started:.1f} s; "
        f"points in: {result.input_points}; points out: {len(result.points)}; "
        f"device: {result.device}; written: {args.output}",
        file=sys.stderr,
    )
    return 0


# ---- labels ----------------------------------------------------------------
def cmd_labels(args: argparse.Namespace) -> int:
    import numpy as np

    from selfsample.io import read_scan, write_scan
    from selfsample.pipeline import label_cloud

    params = _params_or_fail(args)
    if Path(args.output).suffix.lower() != ".ply":
        raise CliError("labels are written as a PLY vertex property: give an output ending in .ply")
    check_writable(Path(args.output))
    cloud = read_scan(args.input)
    labels = label_cloud(cloud, params)
    write_scan(args.output, cloud.points, cloud.normals, extra={"label": labels.astype(np.uint8)})
    print(
        f"{int(labels.sum())} of {len(labels)} points positive ({labels.mean():.1%}) "
        f"for mode {params.mode.value}; written: {args.output}",
        file=sys.stderr,
    )
    return 0


def check_writable(path: Path) -> None:
    """Fail before any work when ``path`` cannot be written (a run must not
    train for its whole budget and then lose the result); ``selfsample
    submit`` checks its ``-o`` with it before the upload."""
    import os

    folder = path.parent                             # Path("o.ply").parent is Path(".")
    if folder.exists() and not folder.is_dir():
        raise CliError(f"cannot write {path}: {folder} is not a folder")
    if not folder.is_dir():
        raise CliError(f"cannot write {path}: folder {folder} does not exist")
    if path.is_dir():
        raise CliError(f"cannot write {path}: it is a folder")
    if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise CliError(f"cannot write {path}: permission denied")


def _params_or_fail(args: argparse.Namespace) -> JobParams:
    try:
        return job_params_from_args(args)
    except ValidationError as exc:
        raise CliError(f"invalid job parameters: {describe_validation_error(exc)}") from None


# ---- the parser -------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    try:
        release = version("selfsample")
    except PackageNotFoundError:                     # run from a source tree
        release = "unknown"
    parser = argparse.ArgumentParser(
        prog="selfsample",
        description="Self-sampling point cloud consolidation (Metzer et al., TOG 2021).",
    )
    parser.add_argument("--version", action="version", version=f"selfsample {release}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("consolidate", help="train on one scan and write the consolidated cloud")
    p.add_argument("input", help="input scan (.ply, .xyz, .txt, .pts, .csv)")
    p.add_argument("-o", "--output", required=True, help="output file; .ply or .xyz picks the format")
    p.add_argument("--ascii", action="store_true", help="write ascii PLY instead of binary")
    add_job_options(p, exclude=frozenset({"label", "callback_url"}))  # service-only parameters
    p.set_defaults(func=cmd_consolidate)

    p = sub.add_parser("labels", help="write the input with the positive/negative labels the sampler balances")
    p.add_argument("input", help="input scan")
    p.add_argument("-o", "--output", required=True, help="output .ply with a 'label' vertex property")
    p.add_argument("--mode", default=None, help="sharp, sparse or denoise (default: sharp)")
    p.add_argument("--k", default=None, help="neighbours for normals and labels (default: per mode)")
    p.add_argument("--seed", default=None, help="seed of the k-means in sparse mode (default: 0)")
    p.set_defaults(func=cmd_labels)

    _add_service_commands(sub)
    return parser


def _add_service_commands(sub) -> None:
    """serve, submit and gc live in the service and worker packages; load them lazily."""
    try:
        from service.serve import add_serve_parser
        from service.client import add_submit_parser
        from worker.gc_command import add_gc_parser
    except ImportError as exc:  # engine installed without the service
        missing = str(exc)
        for name in ("serve", "submit", "gc"):
            p = sub.add_parser(name, help=f"(unavailable: {missing})")
            p.set_defaults(func=lambda args, m=missing: _unavailable(m))
        return
    add_serve_parser(sub)
    add_submit_parser(sub)
    add_gc_parser(sub)


def _unavailable(reason: str) -> int:
    print(f"selfsample: this command needs the service package ({reason})", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    from selfsample.io import ScanError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ScanError, CliError) as exc:
        print(f"selfsample: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:                      # e.g. cuda asked for, none present
        print(f"selfsample: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
