"""The benchmark commands the docs print exist, and the engine benchmarks answer ``--help`` under their names."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys

import pytest

from harness import REPO

COMMAND = re.compile(r"python -m (benchmarks(?:\.\w+)*)")


def documented_modules() -> dict[str, str]:
    """Every ``python -m benchmarks...`` module named in the README, docs/ and benchmarks/, with one file naming it."""
    files = [
        REPO / "README.md",
        *sorted((REPO / "docs").glob("*.md")),
        *sorted((REPO / "benchmarks").rglob("*.md")),
        *sorted((REPO / "benchmarks").rglob("*.py")),
    ]
    found: dict[str, str] = {}
    for path in files:
        for name in COMMAND.findall(path.read_text(errors="replace")):
            found.setdefault(name, str(path.relative_to(REPO)))
    return found


def test_the_docs_name_benchmark_commands():
    names = documented_modules()
    assert {"benchmarks.speed.training", "benchmarks.quality", "benchmarks.reliability.chaos"} <= set(names)


@pytest.mark.parametrize("name, where", sorted(documented_modules().items()))
def test_every_documented_benchmark_command_names_a_runnable_module(name, where):
    spec = importlib.util.find_spec(name)
    assert spec is not None, f"{where} names `python -m {name}`, which does not exist"
    if spec.submodule_search_locations is not None:  # a package runs through its __main__
        assert importlib.util.find_spec(name + ".__main__") is not None, f"{where}: {name} has no __main__"


@pytest.mark.parametrize(
    "name",
    [
        "benchmarks.speed.training",
        "benchmarks.speed.labels",
        "benchmarks.speed.contention",
        "benchmarks.quality.cube_curve",
    ],
)
def test_engine_benchmarks_answer_help_under_their_module_names(name):
    done = subprocess.run([sys.executable, "-m", name, "--help"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: python -m {name}")
