#!/usr/bin/env bash
# The development checks, as .ci/run runs them (the dev extra: bash
# scripts/setup.sh --test): the import layers, formatting, lint and types.
# Settings live in pyproject.toml ([tool.importlinter], [tool.ruff], [tool.mypy]).
#   bash scripts/lint.sh
# To apply ruff's fixes and formatting: .venv/bin/ruff check --fix . && .venv/bin/ruff format .
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
"$BIN/lint-imports" --no-logo
"$BIN/ruff" format --check .
"$BIN/ruff" check .
"$BIN/mypy"
