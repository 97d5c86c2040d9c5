"""What both command lines share about the terminal: where progress goes, ``--version``, and
how a command fails (its exit codes and one line per problem on stderr).

So that `mission-planner` and `mission-sim` agree, a status line or a progress bar goes to stderr
only when it is a terminal and ``NO_COLOR`` is not set (to a non-empty value, https://no-color.org);
in a pipe, a log or under ``NO_COLOR`` a long run prints nothing but its result. rich's Console
drops colour in the same cases.
"""

from __future__ import annotations

import gc
import math
import os
from collections.abc import Callable, Iterable
from importlib.metadata import version
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from rich.console import Console

    from protocol.progress import Progress

__all__ = [
    "BAD_INPUT",
    "FAILED",
    "LOG_WIDTH",
    "directory_option",
    "fail",
    "figure_option",
    "note",
    "output_console",
    "print_written",
    "progress_console",
    "run_app",
    "seconds_option",
    "version_callback",
    "write_figure",
]

FAILED = 1
"""Exit code of a job that failed (a vessel, a link, a daemon, the run itself)."""
BAD_INPUT = 2
"""Exit code of bad input (a file, an option): nothing was done."""
LOG_WIDTH = 200
"""Columns of a command's result in a pipe or a log: its widest table whole."""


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
    would read as style tags, dropping "[old]" and failing on "[/x]". In a pipe or a log it is
    :data:`LOG_WIDTH` columns wide (unless ``COLUMNS`` says), not rich's 80, which cut a study's
    table down to "0.27…"."""
    from rich.console import Console

    console = Console(highlight=False, markup=False)
    if not console.is_terminal and "COLUMNS" not in os.environ:
        console.width = LOG_WIDTH
    return console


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
        TextColumn,
        TimeRemainingColumn,
    )

    from protocol.progress import Progress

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


def figure_option(value: Path | None) -> Path | None:
    """A ``--plot FILE`` option's callback: the file the figure will be written to, checked
    before any work is done, so that a study is not lost to a bad name at its end.

    Its suffix names the format (png, pdf, svg, ... as matplotlib writes them); a name without
    one gets ``.png``, the file matplotlib writes then, so that "wrote FILE" names it. A suffix
    matplotlib does not write, or a directory in its place, is bad input (exit 2); its missing
    parent directories are made, as the mission files' directories are.
    """
    if value is None:
        return None
    path = value if value.suffix else value.with_suffix(".png")
    if value.is_dir() or path.is_dir():  # a directory named, or one in the .png's place
        raise typer.BadParameter(f"{value}: is a directory")
    from matplotlib.backend_bases import FigureCanvasBase  # deferred: the figure needs it anyway

    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise typer.BadParameter(
            f"{value}: {path.suffix!r} is no figure format matplotlib writes "
            f"({', '.join(sorted(formats))})"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise typer.BadParameter(f"{value}: cannot make its directory: {exc.strerror}") from None
    return path


def print_written(console: Console, paths: Iterable[Path]) -> None:
    """A line for each file written, its path whole (not wrapped: a script reads it)."""
    for path in paths:
        console.print(f"wrote {path}", soft_wrap=True, markup=False)


def write_figure(write: Callable[[], object], path: Path) -> None:
    """Draw a figure after the results were printed: an OSError (a full disk, a directory taken
    away meanwhile) is one line and exit 1, the results already out."""
    try:
        write()
    except OSError as exc:
        raise fail(f"--plot: cannot write {path}: {exc.strerror or exc}", FAILED) from None


def directory_option(value: Path | None) -> Path | None:
    """An output directory option's callback (``--plot DIR``): checked before any work is done,
    made with its parents; something else in its place is bad input (exit 2)."""
    if value is None:
        return None
    if value.exists() and not value.is_dir():
        raise typer.BadParameter(f"{value}: exists and is not a directory")
    try:
        value.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise typer.BadParameter(f"{value}: cannot make it: {exc.strerror}") from None
    return value


def seconds_option(value: float | None) -> float | None:
    """A duration option's callback (``--timeout``, ``--interval``): a finite number of seconds
    above 0, else bad input naming the option (a NaN passes a range check)."""
    if value is not None and not 0.0 < value < math.inf:
        raise typer.BadParameter(f"{value!r} is not a number of seconds above 0")
    return value


def version_callback(command: str) -> Callable[[bool], None]:
    """The eager ``--version`` option's callback: print ``{command} {version}`` and exit."""

    def print_version(value: bool) -> None:
        if value:
            typer.echo(f"{command} {version('auvloc')}")
            raise typer.Exit()

    return print_version
