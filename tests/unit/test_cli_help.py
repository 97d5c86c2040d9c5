"""Every command's --help shows every word of its help texts.

The help is rendered by rich, which reads "[word]" as a style tag and drops it: a scenario
section named in a help text ("the scenario's [sim] seed") vanished from the screen. Every
command of both CLIs, every help text, as a user sees it.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest
import typer
from typer import rich_utils
from typer.main import get_command
from typer.testing import CliRunner

from mission_planner.cli import app as planner_app
from sim.cli import app as sim_app

_BOX = re.compile(r"[│╭╮╰╯─]")


def commands(app: typer.Typer) -> Iterator[tuple[list[str], Any]]:
    """(the arguments after the program's name, the command) for the app and every subcommand."""

    def walk(path: list[str], command: Any) -> Iterator[tuple[list[str], Any]]:
        yield path, command
        for name, sub in getattr(command, "commands", {}).items():
            yield from walk([*path, name], sub)

    yield from walk([], get_command(app))


def shown(text: str) -> str:
    """A help text as the screen shows it: markup escapes undone, the box drawn away, one space."""
    return " ".join(_BOX.sub(" ", text.replace("\\[", "[")).split())


CASES = [
    pytest.param(app, path, command, id=" ".join([name, *path]))
    for name, app in (("mission-planner", planner_app), ("mission-sim", sim_app))
    for path, command in commands(app)
]


@pytest.fixture(autouse=True)
def wide_help(monkeypatch):
    """Help on a screen wide enough that no help text wraps (typer reads TERMINAL_WIDTH once)."""
    monkeypatch.setattr(rich_utils, "MAX_WIDTH", 2000)


@pytest.mark.parametrize(("app", "path", "command"), CASES)
def test_every_help_text_is_shown_whole(app, path, command):
    result = CliRunner().invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    screen = shown(result.output)
    texts = [command.help or ""] + [getattr(param, "help", None) or "" for param in command.params]
    for text in texts:
        # the first paragraph: typer shows a docstring's first lines, then its own layout
        first = shown(text.split("\n\n")[0])
        assert first in screen, f"{first!r} is not in the help of {path}"


def test_the_section_names_in_the_help_are_there():
    result = CliRunner().invoke(sim_app, ["run", "--help"])
    assert "Override the scenario's [sim] seed." in shown(result.output)
    assert "under the scenario's [zenoh]." in shown(result.output)


@pytest.mark.parametrize(("app", "path", "command"), CASES)
def test_no_word_of_the_help_is_cut_at_80_columns(app, path, command, monkeypatch):
    # A word longer than its column ends in an ellipsis: `upload --help` showed
    # "zenoh:auvloc/vessels/asv1…" on an 80-column terminal.
    monkeypatch.setattr(rich_utils, "MAX_WIDTH", 80)
    result = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    cut = [line for line in result.output.splitlines() if "…" in line]
    assert cut == [], f"{path}: {cut}"
