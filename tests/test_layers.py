"""The layers point one way (service -> worker -> selfsample), checked by
``lint-imports`` against the contracts in pyproject.toml, as ``.ci/run`` does."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("importlinter", reason="lint-imports comes with the dev extra: pip install -e '.[dev]'")

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("selfsample", "worker", "service", "benchmarks", "harness", "tests")  # [tool.importlinter] root_packages


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(Path(sys.executable).parent / "lint-imports"), "--no-cache", "--no-logo"],
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=60,
    )


def _copy_of_the_repo(dest: Path) -> Path:
    for name in PACKAGES:
        shutil.copytree(REPO / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "static", "out"))
    shutil.copy(REPO / "pyproject.toml", dest / "pyproject.toml")
    return dest


def test_the_repository_keeps_every_import_contract():
    r = lint_imports(REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 broken" in r.stdout


def test_an_engine_module_importing_the_service_breaks_the_layers_contract(tmp_path):
    root = _copy_of_the_repo(tmp_path)
    with open(root / "selfsample" / "options.py", "a") as f:  # a back-edge, hidden in a function
        f.write("\n\ndef _reach_up():\n    from service.client import SelfsampleClient\n")
    r = lint_imports(root)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Layers point one way" in r.stdout and "BROKEN" in r.stdout
    assert "selfsample.options -> service.client" in r.stdout


def test_a_shipped_package_importing_the_benchmarks_breaks_its_contract(tmp_path):
    root = _copy_of_the_repo(tmp_path)
    with open(root / "worker" / "keys.py", "a") as f:
        f.write("\n\nimport benchmarks.speed.training\n")
    r = lint_imports(root)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "worker.keys -> benchmarks.speed.training" in r.stdout


def test_a_shipped_package_importing_the_test_harness_breaks_its_contract(tmp_path):
    root = _copy_of_the_repo(tmp_path)
    with open(root / "service" / "cli.py", "a") as f:
        f.write("\n\ndef _fixtures():\n    from harness.shapes import cube_points\n")
    r = lint_imports(root)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "never import the test harness" in r.stdout and "service.cli -> harness.shapes" in r.stdout
