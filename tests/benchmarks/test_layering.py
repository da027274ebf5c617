"""Tests and benchmarks share the top-level ``harness`` package and nothing else: no conftest, no import cycle."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

from harness import REPO

HARNESS_MODULES = sorted(p.stem for p in (REPO / "harness").glob("*.py") if p.stem != "__init__")


def imported_modules(path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def test_harness_loads_without_pytest_the_tests_or_benchmarks():
    code = (
        "import importlib, json, sys\n"
        f"for m in {HARNESS_MODULES!r}: importlib.import_module('harness.' + m)\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('pytest', '_pytest', 'tests', 'benchmarks')"
        " or m.endswith('conftest'))))"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == []


def test_benchmarks_never_import_the_tests():
    for path in sorted((REPO / "benchmarks").rglob("*.py")):
        for name in imported_modules(path):
            assert name != "tests" and not name.startswith("tests."), f"{path.relative_to(REPO)} imports {name}"
