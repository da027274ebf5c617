#!/usr/bin/env bash
# Refreshes constraints.txt: the exact versions of everything in .venv, which
# scripts/setup.sh installs with (pip's -c), so a fresh machine gets the
# versions the tests last passed with rather than whatever was released since.
#   bash scripts/freeze-constraints.sh            # after the tests pass in .venv
#   PYTHON=/other/venv/bin/python bash scripts/freeze-constraints.sh
# The project itself is left out (an editable install, or a built one). torch
# loses its local build label (2.13.0+cpu -> 2.13.0), so a CUDA build of the
# same release satisfies the pin too.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-.venv/bin/python}

{
    echo "# The versions the tests passed with: scripts/setup.sh installs with these (pip -c)."
    echo "# Regenerate with: bash scripts/freeze-constraints.sh (from .venv, after the tests pass)."
    "$PYTHON" -m pip freeze --exclude-editable --disable-pip-version-check \
        | grep -viE '^selfsample( |=|@)' \
        | sed -E 's/^(torch==[^+]+)\+.*$/\1/'
} > constraints.txt.new
mv constraints.txt.new constraints.txt
echo "constraints.txt: $(grep -vc '^#' constraints.txt) pins"
