"""What both command lines share about the terminal: where progress goes, ``--version``, and
how a command fails (its exit codes and one line per problem on stderr).

So that `mission-planner` and `mission-sim` agree, a status line or a progress bar goes to stderr
only when it is a terminal and ``NO_COLOR`` is not set (to a non-empty value, https://no-color.org);
in a pipe, a log or under ``NO_COLOR`` a long run prints nothing but its result. rich's Console
drops colour in the same cases.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Callable
from importlib.metadata import version
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress

__all__ = [
    "BAD_INPUT",
    "FAILED",
    "fail",
    "note",
    "output_console",
    "progress_console",
    "run_app",
    "version_callback",
]

FAILED = 1
"""Exit code of a job that failed (a vessel, a link, a daemon, the run itself)."""
BAD_INPUT = 2
"""Exit code of bad input (a file, an option): nothing was done."""


def run_app(app: typer.Typer) -> None:
    """Run a command line, as its console script's entry point.

    On the way out the heap is frozen (gc.freeze): the interpreter's last garbage collection then
    skips every object made so far, which for a command that loaded numpy, pydantic's models and
    pymavlink's dialects (and scipy) is 60-70 ms of its exit. Whatever is left is still freed by
    reference counting as the modules are cleared; only objects in a reference cycle go
    unfinalised, and the commands close their files, sessions and connections themselves.
    """
    try:
        app()
    finally:
        gc.freeze()


def fail(message: str, code: int = BAD_INPUT) -> typer.Exit:
    """Print ``message`` (one line per problem) on stderr; the Exit to raise with ``code``."""
    note(message)
    return typer.Exit(code)


def note(message: str) -> None:
    """Print ``message`` on stderr as it is (no markup, no highlighting, no wrapping): what a
    command says beside its result."""
    # rich is imported where it is used: some 20-25 ms of start-up that a command which prints
    # nothing but its result (`plan --json`) never needs.
    from rich.console import Console

    Console(stderr=True, highlight=False, soft_wrap=True).print(message, markup=False)


def output_console() -> Console:
    """The stdout Console a command prints its result on: numbers not highlighted, and no markup,
    since what it prints holds text from outside (a path, a plan's reason from the bus) that rich
    would read as style tags, dropping "[old]" and failing on "[/x]"."""
    from rich.console import Console

    return Console(highlight=False, markup=False)


def progress_console() -> Console | None:
    """A stderr Console to show progress on, or None when there should be none."""
    from rich.console import Console

    console = Console(stderr=True)
    if not console.is_terminal or os.environ.get("NO_COLOR"):
        return None
    return console


def task_progress() -> Progress:
    """A progress bar of counted steps (description, bar, done of total, time left) on
    :func:`progress_console`'s console, disabled when there is none; it leaves nothing behind."""
    from rich.progress import (  # deferred: only the long-running commands show one
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    console = progress_console()
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=console is None,
    )


def version_callback(command: str) -> Callable[[bool], None]:
    """The eager ``--version`` option's callback: print ``{command} {version}`` and exit."""

    def print_version(value: bool) -> None:
        if value:
            typer.echo(f"{command} {version('auvloc')}")
            raise typer.Exit()

    return print_version
