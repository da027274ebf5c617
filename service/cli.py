"""The ``selfsample`` console command: consolidate, labels, serve, submit, gc.

It sits above all three layers, so it is the one place that wires them
together: the engine's ``consolidate`` and ``labels``
(:mod:`selfsample.cli`), the worker's retention sweep ``gc``
(:mod:`worker.gc_command`) and the service's ``serve`` (:mod:`service.serve`)
and ``submit`` (:mod:`service.submit`). The layers below never import it
(the import-linter contracts in pyproject.toml check that).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from selfsample.cli import add_engine_commands, root_parser, run_command
from service.serve import add_serve_parser
from service.submit import add_submit_parser
from worker.gc_command import add_gc_parser


def build_parser() -> argparse.ArgumentParser:
    """Every command, in the order ``selfsample --help`` lists them."""
    parser, sub = root_parser()
    add_engine_commands(sub)
    add_serve_parser(sub)
    add_submit_parser(sub)
    add_gc_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The console script's entry (``[project.scripts]``) and ``python -m service.cli``."""
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
