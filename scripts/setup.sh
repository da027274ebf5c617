#!/usr/bin/env bash
# Sets up a fresh machine: a virtual environment in .venv with the project.
#   bash scripts/setup.sh          # run the service:  .venv/bin/selfsample serve
#   bash scripts/setup.sh --test   # also what the tests need (pytest extras,
#                                  # lint-imports, ruff, mypy, Chromium for the browser
#                                  # tests, compose)
# Every install is held to constraints.txt (pip -c): the versions the tests
# passed with (scripts/freeze-constraints.sh refreshes it).
# torch is installed first and pinned (constraints.txt's torch, 2.13.0): on
# these machines that is a CPU build from local disk, and later installs keep
# it instead of pulling a multi-GB CUDA build. Set TORCH_SPEC to choose
# another build; a torch already in .venv is kept as it is.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-$(grep -m1 '^torch==' constraints.txt)}

if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
# The pins less torch's, which is whichever build is installed next (or was already).
PINS=$(mktemp)
trap 'rm -f "$PINS"' EXIT
grep -v '^torch==' constraints.txt > "$PINS"
PIP=(.venv/bin/python -m pip install -q --disable-pip-version-check -c "$PINS")
.venv/bin/python -c "import torch" 2>/dev/null || "${PIP[@]}" "$TORCH_SPEC"
.venv/bin/python -c "from importlib.metadata import version; print('torch==' + version('torch'))" >> "$PINS"

if [ "${1:-}" != "--test" ]; then
    "${PIP[@]}" -e .
    exit 0
fi

"${PIP[@]}" -e ".[test,s3,bench,dev]"
# System packages for the browser tests and the compose check (Debian).
need=()
[ -x /usr/bin/chromium ] || need+=(chromium)
command -v docker-compose >/dev/null 2>&1 || docker compose version >/dev/null 2>&1 || need+=(docker-compose)
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq >/dev/null
        apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
    else
        echo "setup: please install ${need[*]} (the browser tests and compose check need them)" >&2
    fi
fi
