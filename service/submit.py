"""``selfsample submit``: send a scan from a scanning station, follow the job, fetch the result.

The command is a thin shell over :class:`service.client.SelfsampleClient`,
which does the retrying, polling and checked downloads; this module owns
what a station's script sees: the flags, a progress bar on stderr, one line
per outcome and an exit status it can branch on.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any, get_args

from selfsample.options import CliError, check_writable
from service.client import ApiError, ChecksumMismatch, JobFailed, SelfsampleClient, Unreachable
from worker.keys import STORED_RESULTS, ResultFormat, result_format_of

# selfsample.io.FORMATS, spelt out: the station client does not load the readers (laspy, pye57) to name them.
SCAN_FORMATS = ("ply", "xyz", "las", "laz", "e57", "obj", "off")

# The exit statuses a station's script can branch on.
EXIT_OK = 0
EXIT_JOB_FAILED = 1
EXIT_REJECTED = 2
EXIT_UNREACHABLE = 3
EXIT_CORRUPT = 4


def add_submit_parser(subparsers: Any) -> None:
    """``selfsample submit SCAN --server URL ...`` (:mod:`service.cli` wires it in)."""
    p = subparsers.add_parser(
        "submit",
        help="send a scan to a selfsample server (and wait for the result)",
        description="Upload a scan as a consolidation job; with --wait or -o, follow it and download the result.",
    )
    p.add_argument(
        "scan", type=Path, help="the scan: .ply, .xyz/.txt/.pts/.csv text, .las/.laz, .e57, .obj/.off (vertices)"
    )
    p.add_argument(
        "--server", default=os.environ.get("SELFSAMPLE_SERVER"), help="base URL of the server (env SELFSAMPLE_SERVER)"
    )
    p.add_argument("--api-key", default=os.environ.get("SELFSAMPLE_API_KEY"), help="API key (env SELFSAMPLE_API_KEY)")
    p.add_argument("--wait", action="store_true", help="wait until the job has finished")
    p.add_argument("-o", "--output", type=Path, help="write the result here (implies --wait)")
    p.add_argument(
        "--format", choices=get_args(ResultFormat), help="result format (default: from -o's extension; else ply)"
    )
    p.add_argument(
        "--mesh",
        dest="mesh_path",
        type=Path,
        help="also reconstruct a surface (--mesh-method, default alpha_wrap) and write it here: "
        ".ply, .obj or .stl (implies --wait)",
    )
    p.add_argument(
        "--scan-format", choices=SCAN_FORMATS, help="format of SCAN (default: the server detects it from the content)"
    )
    p.add_argument("--idempotency-key", help="reuse a key to make a resubmission return the same job")
    p.add_argument("--timeout", type=float, default=None, help="give up waiting after this many seconds")
    p.add_argument("--retries", type=int, default=6, help="retries on connection errors and 5xx (default 6)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    from selfsample.options import add_job_options
    from worker.request import JobRequest

    names = add_job_options(p, JobRequest)
    p.set_defaults(func=run_submit, _job_fields=names)


# The failures reported as their own message, and the exit status each gives.
_EXIT_FOR: dict[type[BaseException], int] = {
    CliError: EXIT_REJECTED,
    FileNotFoundError: EXIT_REJECTED,
    ChecksumMismatch: EXIT_CORRUPT,
    JobFailed: EXIT_JOB_FAILED,
    Unreachable: EXIT_UNREACHABLE,
    TimeoutError: EXIT_UNREACHABLE,
}


def run_submit(args: argparse.Namespace) -> int:
    if not args.server:
        print("selfsample submit: --server URL is required (or set SELFSAMPLE_SERVER)", file=sys.stderr)
        return EXIT_REJECTED
    params = {name: getattr(args, name) for name in args._job_fields if getattr(args, name) is not None}
    try:
        if args.output:
            check_writable(args.output)  # before the upload: the result must have somewhere to go
        if args.mesh_path:
            params["mesh"] = _mesh_method(args.mesh_path, params.get("mesh"))
        with SelfsampleClient(args.server, args.api_key, retries=args.retries) as client:
            job = client.submit(args.scan, params, idempotency_key=args.idempotency_key, scan_format=args.scan_format)
            print(job["id"])
            if not (args.wait or args.output or args.mesh_path):
                return EXIT_OK
            with _ProgressBar(disabled=args.quiet) as bar:
                job = client.wait(job["id"], timeout=args.timeout, on_update=bar.update)
            _summary(job)
            if args.output:
                checksums = (job.get("result") or {}).get("sha256") or {}
                fmt = args.format or result_format_of(args.output)
                stored = STORED_RESULTS.get(fmt)  # the other formats are checked against their download's ETag
                out = client.download(job["id"], args.output, fmt, sha256=checksums.get(stored) if stored else None)
                print(f"wrote {out}", file=sys.stderr)
            if args.mesh_path:
                print(f"wrote {client.download_mesh(job['id'], args.mesh_path)}", file=sys.stderr)
            return EXIT_OK
    except ApiError as exc:
        print(f"selfsample submit: the server refused (HTTP {exc.status}): {exc.reason}", file=sys.stderr)
        return EXIT_REJECTED
    except tuple(_EXIT_FOR) as exc:
        print(f"selfsample submit: {exc}", file=sys.stderr)
        return next(code for kind, code in _EXIT_FOR.items() if isinstance(exc, kind))
    except KeyboardInterrupt:
        print("selfsample submit: interrupted; the job keeps running on the server", file=sys.stderr)
        return 130


def _mesh_method(path: Path, asked: str | None) -> str:
    """The mesh method a job with ``--mesh PATH`` asks for, checked before the upload."""
    from selfsample.mesh import DEFAULT_METHOD, mesh_format

    try:
        mesh_format(path)
    except ValueError as exc:
        raise CliError(f"--mesh {exc}") from None
    if asked == "none":
        raise CliError(f"--mesh {path} asks for a mesh, and --mesh-method none for none")
    check_writable(path)
    return asked or DEFAULT_METHOD


def _summary(job: dict[str, Any]) -> None:
    r = job.get("result") or {}
    resumed = f", resumed from iteration {r['resumed_from']}" if r.get("resumed_from") else ""
    print(
        f"job {job['id']} succeeded: {r.get('points')} points after {r.get('iterations')} iterations "
        f"({r.get('stop_reason')}, {r.get('train_seconds', 0):.1f} s training{resumed})",
        file=sys.stderr,
    )


class _ProgressBar:
    """A tqdm bar over the share of training done (0..1000), fed from polled job states.

    Not over iterations: under a time budget a job may end at 14 of 20000
    iterations, and tqdm's ETA from iterations would say hours. The share and
    the seconds left come from the server (``progress.fraction`` and
    ``remaining``), which know both limits.
    """

    STEPS = 1000

    def __init__(self, disabled: bool, file: Any = None) -> None:
        self.disabled = disabled
        self.file = file
        self.bar: Any = None  # a tqdm bar once the first update arrives

    def __enter__(self) -> _ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()

    def update(self, job: dict[str, Any]) -> None:
        if self.disabled:
            return
        from tqdm import tqdm

        progress = job.get("progress") or {}
        if self.bar is None:
            self.bar = tqdm(
                total=self.STEPS,
                file=self.file or sys.stderr,
                dynamic_ncols=True,
                bar_format="{l_bar}{bar}| [{elapsed}{postfix}]",
            )
        fraction = 1.0 if job["state"] == "succeeded" else (progress.get("fraction") or 0.0)
        self.bar.n = round(min(max(fraction, 0.0), 1.0) * self.STEPS)
        post: dict[str, Any] = {"state": job["state"]}
        if progress.get("iteration"):
            post["it"] = progress["iteration"]
        if progress.get("remaining") is not None and job["state"] == "training":
            post["left"] = f"{progress['remaining']:.0f}s"
        if progress.get("loss") is not None:
            post["loss"] = f"{progress['loss']:.4g}"
        if progress.get("novelty") is not None:
            post["novelty"] = f"{progress['novelty']:.3g}"
        self.bar.set_postfix(post, refresh=False)
        self.bar.refresh()
