"""Tests and benchmarks share ``tests.support`` and nothing else: no conftest, no import cycle."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

from tests.support import REPO

SUPPORT_MODULES = sorted(p.stem for p in (REPO / "tests" / "support").glob("*.py") if p.stem != "__init__")


def imported_modules(path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def test_support_loads_without_pytest_a_conftest_or_benchmarks():
    code = (
        "import importlib, json, sys\n"
        f"for m in {SUPPORT_MODULES!r}: importlib.import_module('tests.support.' + m)\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('pytest', '_pytest', 'benchmarks')"
        " or m.endswith('conftest'))))"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == []


def test_benchmarks_import_from_tests_only_the_support_package():
    for path in sorted((REPO / "benchmarks").rglob("*.py")):
        for name in imported_modules(path):
            if name == "tests" or name.startswith("tests."):
                assert name.startswith("tests.support"), f"{path.relative_to(REPO)} imports {name}"
