"""`make report` names only commands that exist and accept their arguments.

`make -n report` prints the recipe without running it; every `rapins-grav ...` line is parsed by the CLI's own
parser, and every `python -m rapins_grav...` line by the study's own `main`, stopped right after its argument parsing
(no study runs, so the test costs about a second). Other `python -m` modules (pip, venv, compileall of the install
step) must at least be importable."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHELL_OPERATORS = {">", ">>", "|", "&&", ";", "2>", "<"}


class _Parsed(Exception):
    """Raised in place of running a study once its arguments have parsed."""


def report_commands() -> list[list[str]]:
    """The command lines of `make -n report`, each cut at its first shell operator (a redirection, a pipe)."""
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    out = subprocess.run(["make", "-n", "report"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    commands = []
    for line in out.splitlines():
        words = shlex.split(line, comments=True)
        cut = next((i for i, w in enumerate(words) if w in SHELL_OPERATORS), len(words))
        if words[:cut]:
            commands.append(words[:cut])
    return commands


def _is_python(word: str) -> bool:
    return Path(word).name.startswith("python")


def cli_lines(commands) -> list[list[str]]:
    return [c[1:] for c in commands if Path(c[0]).name == "rapins-grav"]


def module_lines(commands) -> list[list[str]]:
    return [c[2:] for c in commands if _is_python(c[0]) and len(c) > 2 and c[1] == "-m"]


def parse_study(argv: list[str], monkeypatch) -> None:
    """Import the study module of `argv[0]` and run its `main(argv[1:])` until its parser has parsed the rest."""
    module = importlib.import_module(argv[0])
    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        original(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    try:
        with pytest.raises(_Parsed):
            module.main(argv[1:])
    finally:
        monkeypatch.setattr(argparse.ArgumentParser, "parse_args", original)


def test_the_report_target_names_the_studies_and_runs():
    commands = report_commands()
    cli, modules = cli_lines(commands), module_lines(commands)
    assert {c[0] for c in cli} >= {"run", "sweep", "map", "predict"}
    studies = {m[0] for m in modules if m[0].startswith("rapins_grav.")}
    assert studies >= {"rapins_grav.studies.paper", "rapins_grav.studies.integrity_report",
                       "rapins_grav.studies.false_fix", "rapins_grav.studies.robustness"}


def test_every_rapins_grav_command_of_the_report_parses():
    from rapins_grav.cli.main import build_parser

    bad = []
    for argv in cli_lines(report_commands()):
        try:
            build_parser().parse_args(argv)
        except SystemExit as e:
            bad.append(f"rapins-grav {' '.join(argv)} (exit {e.code})")
    assert not bad, "report commands the CLI refuses: " + "; ".join(bad)


def test_every_python_module_of_the_report_exists_and_parses(monkeypatch):
    bad = []
    for argv in module_lines(report_commands()):
        if not argv[0].startswith("rapins_grav."):
            if importlib.util.find_spec(argv[0]) is None:
                bad.append(f"python -m {argv[0]}: no such module")
            continue
        try:
            parse_study(argv, monkeypatch)
        except SystemExit as e:
            bad.append(f"python -m {' '.join(argv)} (exit {e.code})")
        except ImportError as e:
            bad.append(f"python -m {argv[0]}: {e}")
    assert not bad, "report commands that do not resolve: " + "; ".join(bad)


def test_the_check_finds_a_wrong_command(monkeypatch):
    """A misspelt option and a missing study are caught (the checks above can fail)."""
    from rapins_grav.cli.main import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["sweep", "scenarios/integrity_sweep.toml", "--wokers", "2"])
    with pytest.raises(SystemExit):
        parse_study(["rapins_grav.studies.paper", "--runs", "8"], monkeypatch)
    with pytest.raises(ImportError):
        parse_study(["rapins_grav.studies.no_such_study"], monkeypatch)
