"""The README stays a front door: short, with the two quick-start commands that .ci/run
and a newcomer run, and a command table that names every command the CLI has (read from
the parser itself, so a new or renamed command fails here until the table says so)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from lfdlog.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_LINES = 300

# The quick start, exactly as a newcomer copies it: the main job, then the whole test suite.
MAIN_JOB = ("python3 -m venv .venv && .venv/bin/pip install -q -e . && id=$(date +%Y%m%d-%H%M%S) && "
            ".venv/bin/lfdlog simulate --session-id \"$id\" && .venv/bin/lfdlog info \"sessions/$id.mcap\"")
TEST_SUITE = "python3 -m venv .venv && .venv/bin/pip install -q -e '.[dev]' && .venv/bin/python -m pytest -q -n 2"


def commands(parser: argparse.ArgumentParser, prefix: str = "lfdlog") -> set[str]:
    """Every leaf command, e.g. ``lfdlog info`` and ``lfdlog study run``."""
    found: set[str] = set()
    for action in parser._actions:  # argparse exposes subcommands only through its actions
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found |= commands(sub, f"{prefix} {name}") or {f"{prefix} {name}"}
    return found


def table_commands(text: str) -> list[str]:
    """The first column of the "## Commands" table, e.g. ``lfdlog study run``."""
    section = text.split("\n## Commands\n", 1)[1].split("\n## ", 1)[0]
    return [m.group(1) for m in re.finditer(r"^\| `(lfdlog[^`]*)` \|", section, re.MULTILINE)]


def test_readme_is_short() -> None:
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_LINES, f"README.md has {n} lines (at most {MAX_LINES}): move the rest to a page under docs/"


def test_readme_has_the_two_quick_start_commands() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert MAIN_JOB in lines, "README.md lost its quick-start main-job command"
    assert TEST_SUITE in lines, "README.md lost its quick-start test-suite command"
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    for step in TEST_SUITE.split(" && ")[1:]:  # CI makes its venv itself, then runs the same steps
        assert step in ci, f".ci/run no longer runs the README's test command step {step!r}"


def test_command_table_names_every_command_once() -> None:
    listed = table_commands(README.read_text(encoding="utf-8"))
    actual = commands(build_parser())
    assert len(actual) >= 10, f"the parser walk found too few commands to be right: {sorted(actual)}"
    missing = sorted(actual - set(listed))
    stale = sorted(set(listed) - actual)
    twice = sorted({c for c in listed if listed.count(c) > 1})
    assert not missing, f"README.md's command table lacks {missing}"
    assert not stale, f"README.md's command table names commands the CLI does not have: {stale}"
    assert not twice, f"README.md's command table names these twice: {twice}"
