"""The ``selfsample`` console command (:mod:`service.cli`): every layer's commands under
one program, run as a user runs it (a real subprocess) or parsed as it would parse."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from importlib import import_module
from pathlib import Path

import pytest

import selfsample
from service.cli import build_parser, main

REPO = Path(__file__).resolve().parents[2]


def selfsample_command(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def test_the_console_script_is_the_umbrella_command():
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    module, _, function = scripts["selfsample"].partition(":")
    assert getattr(import_module(module), function) is main


def test_the_version_has_one_source_and_the_command_prints_it():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "selfsample.__version__"}
    r = selfsample_command("--version")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"selfsample {selfsample.__version__}"


@pytest.mark.parametrize("command", [[], ["consolidate"], ["labels"], ["serve"], ["submit"], ["gc"]])
def test_help_of_the_program_and_of_every_subcommand_prints_and_exits_zero(command, capsys):
    with pytest.raises(SystemExit) as done:
        main([*command, "--help"])
    assert done.value.code == 0
    assert capsys.readouterr().out.startswith(" ".join(["usage: selfsample", *command]))


def test_the_program_lists_every_command():
    listed = [
        line.split()[0]
        for line in selfsample_command("--help").stdout.splitlines()
        if line.startswith("    ") and not line.startswith("     ")
    ]
    assert listed == ["consolidate", "labels", "serve", "submit", "gc"]


def test_an_engine_command_keeps_its_one_line_error_and_exit_code(tmp_path, capsys):
    scan = tmp_path / "scan.xyz"
    scan.write_text("0 0 0\n1 0 0\n0 1 0\n")
    assert main(["consolidate", str(scan), "-o", str(tmp_path / "o.ply"), "--p-target", "1.5"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("selfsample: error: invalid job parameters: p_target") and "Traceback" not in err


def test_callback_url_is_a_submit_option_but_not_a_consolidate_one():
    submit = build_parser().parse_args(["submit", "scan.ply", "--callback-url", "http://station/hook"])
    assert submit.callback_url == "http://station/hook"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["consolidate", "scan.ply", "-o", "out.ply", "--callback-url", "http://s/"])


@pytest.mark.parametrize("command", ["serve", "gc"])
def test_invalid_settings_name_the_variable_in_one_line_and_exit_2(command):
    env = {**os.environ, "SELFSAMPLE_RETENTION_DAYS": "-1"}
    r = subprocess.run(
        [sys.executable, "-m", "service.cli", command], cwd=REPO, capture_output=True, text=True, timeout=120, env=env
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert f"selfsample {command}: invalid settings: SELFSAMPLE_RETENTION_DAYS" in r.stderr
