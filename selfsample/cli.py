"""The engine's commands: ``consolidate`` and ``labels``, run in-process.

``python -m selfsample.cli`` runs just these, so the engine alone stays
usable. The ``selfsample`` console command (:mod:`service.cli`) adds
``serve``, ``submit`` and ``gc`` on top: it is built above every layer, so
nothing here knows HTTP or Redis exist.

Job options are generated from :class:`selfsample.params.JobParams` by
:mod:`selfsample.options`, the same model the API and the worker validate
with, so a flag, a form field and a stored job parameter always share one
name and one rule.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import selfsample
from selfsample.options import CliError, add_job_options, check_writable, job_params_or_fail

if TYPE_CHECKING:
    from selfsample.events import ProgressEvent
    from selfsample.params import JobParams


# ---- consolidate ---------------------------------------------------------
class _StepBars:
    """One tqdm bar per step (reading, outliers, labels, training, ...), each
    filled to the share of its own limit, so no step freezes the display:
    training's share is the larger of its time and iteration shares, with
    the iteration, loss, novelty and time left beside it."""

    def __init__(self) -> None:
        self.bar: Any = None
        self.step: str | None = None

    def __call__(self, ev: ProgressEvent) -> None:
        from tqdm import tqdm

        if ev.step is None or ev.step_fraction is None:
            return
        if ev.step.value != self.step:
            self.close()
            self.step = ev.step.value
            self.bar = tqdm(
                total=100,
                desc=f"{self.step:<11}",
                unit="%",
                dynamic_ncols=True,
                file=sys.stderr,
                bar_format="{desc} {percentage:3.0f}%|{bar}| [{elapsed}{postfix}]",
            )
        self.bar.n = round(100 * ev.step_fraction, 1)
        self.bar.set_postfix(self._postfix(ev), refresh=False)
        self.bar.refresh()

    @staticmethod
    def _postfix(ev: ProgressEvent) -> dict[str, str]:
        if ev.step is None or ev.step.value != "training":
            return {"": ev.message} if ev.message else {}
        post = {"it": f"{ev.iteration}"}
        if ev.loss is not None:
            post["loss"] = f"{ev.loss:.2e}"
        if ev.novelty is not None:
            post["novelty"] = f"{ev.novelty:.3f}"
        if ev.remaining is not None:
            post["left"] = f"{ev.remaining:.0f}s"
        return post

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _stop_on_sigint() -> Callable[[], bool]:
    """First Ctrl-C asks the engine to stop (no output is written); a
    second one interrupts at once."""
    requested = {"stop": False}

    def handler(signum: int, frame: FrameType | None) -> None:
        if requested["stop"]:
            raise KeyboardInterrupt
        requested["stop"] = True

    signal.signal(signal.SIGINT, handler)
    return lambda: requested["stop"]


def cmd_consolidate(args: argparse.Namespace) -> int:
    from selfsample.events import JobCanceled, Step, step_event
    from selfsample.io import attributes_for, output_format, read_scan, write_scan
    from selfsample.mesh import write_mesh
    from selfsample.pipeline import consolidate

    params = _with_mesh(job_params_or_fail(args), args.mesh_path)
    kind = output_format(args.output)  # unknown or read-only extension: fail before training
    check_writable(Path(args.output))  # so does a folder that is missing or read-only
    bars = _StepBars()
    started = time.monotonic()
    cloud = read_scan(args.input)  # before any bar: a bad file's error is the only line
    bars(step_event(Step.reading, 1.0, f"{len(cloud.points):,} points"))
    try:
        result = consolidate(cloud, params, on_event=bars, should_stop=_stop_on_sigint())
    except JobCanceled:
        bars.close()
        print("selfsample: canceled; no output written", file=sys.stderr)
        return 130
    bars(step_event(Step.writing, 0.0, str(args.output)))
    carried = attributes_for(kind, result.attributes)
    write_scan(args.output, result.points, result.normals, ascii=args.ascii, extra=carried)
    if result.mesh is not None:
        write_mesh(args.mesh_path, result.mesh)
    bars(step_event(Step.writing, 1.0, str(args.output)))
    bars.close()
    if dropped := [name for name in result.attributes if name not in carried]:
        print(
            f"selfsample: {', '.join(dropped)} not written: {kind.upper()} holds no such field "
            "(.ply, .las and .laz hold every attribute)",
            file=sys.stderr,
        )
    print(
        f"stop reason: {result.stop_reason.value}; iterations: {result.iterations}; "
        f"training: {result.train_seconds:.1f} s; total: {time.monotonic() - started:.1f} s; "
        f"points in: {result.input_points}; points out: {len(result.points)}; "
        f"device: {result.device}; written: {args.output}"
        + (f" and {args.mesh_path} ({len(result.mesh.faces):,} faces)" if result.mesh is not None else ""),
        file=sys.stderr,
    )
    return 0


def _with_mesh(params: JobParams, mesh_path: str | None) -> JobParams:
    """A mesh's file and its method come together: --mesh PATH alone picks the default method."""
    from selfsample.mesh import DEFAULT_METHOD, mesh_format

    if mesh_path is None:
        if params.mesh != "none":
            raise CliError(f"--mesh-method {params.mesh} needs --mesh PATH, the file to write the mesh to")
        return params
    try:
        mesh_format(mesh_path)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    check_writable(Path(mesh_path))
    return params if params.mesh != "none" else params.model_copy(update={"mesh": DEFAULT_METHOD})


# ---- labels ----------------------------------------------------------------
def cmd_labels(args: argparse.Namespace) -> int:
    import numpy as np

    from selfsample.io import read_scan, write_scan
    from selfsample.pipeline import label_cloud

    params = job_params_or_fail(args)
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


# ---- the parser -------------------------------------------------------------
def root_parser() -> tuple[argparse.ArgumentParser, Any]:
    """The ``selfsample`` program (name, description, ``--version``) and its
    subcommand table, for the engine's commands and the umbrella's to join."""
    parser = argparse.ArgumentParser(
        prog="selfsample",
        description="Self-sampling point cloud consolidation (Metzer et al., TOG 2021).",
    )
    parser.add_argument("--version", action="version", version=f"selfsample {selfsample.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    return parser, sub


def add_engine_commands(sub: Any) -> None:
    """``consolidate`` and ``labels``."""
    p = sub.add_parser("consolidate", help="train on one scan and write the consolidated cloud")
    p.add_argument(
        "input", help="input scan (.ply, .xyz, .txt, .pts, .csv, .las, .laz, .e57, .obj, .off; detected from content)"
    )
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help="output file; its extension picks the format: .ply, .xyz, .las, .laz or .e57",
    )
    p.add_argument("--ascii", action="store_true", help="write ascii PLY instead of binary")
    p.add_argument(
        "--mesh",
        dest="mesh_path",
        metavar="PATH",
        help="also write a surface reconstructed from the output: .ply, .obj or .stl "
        "(made with --mesh-method, default alpha_wrap)",
    )
    add_job_options(p)
    p.set_defaults(func=cmd_consolidate)

    p = sub.add_parser("labels", help="write the input with the positive/negative labels the sampler balances")
    p.add_argument("input", help="input scan")
    p.add_argument("-o", "--output", required=True, help="output .ply with a 'label' vertex property")
    p.add_argument("--mode", default=None, help="sharp, sparse or denoise (default: sharp)")
    p.add_argument("--k", default=None, help="neighbours for normals and labels (default: per mode)")
    p.add_argument("--seed", default=None, help="seed of the k-means in sparse mode (default: 0)")
    p.set_defaults(func=cmd_labels)


def build_parser() -> argparse.ArgumentParser:
    """The engine alone: ``consolidate`` and ``labels``."""
    parser, sub = root_parser()
    add_engine_commands(sub)
    return parser


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed command; a bad input is one line and exit code 2, never a traceback."""
    from selfsample.io import ScanError

    try:
        return int(args.func(args) or 0)
    except (ScanError, CliError) as exc:
        print(f"selfsample: error: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # e.g. cuda asked for, none present
        print(f"selfsample: error: {exc}", file=sys.stderr)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m selfsample.cli``: the engine's commands only."""
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
