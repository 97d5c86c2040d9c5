"""Where the commands show progress: a terminal's stderr, unless NO_COLOR asks for plain output.

Shared by both command lines, so that `mission-planner` and `mission-sim` agree: a status line
or a progress bar goes to stderr only when it is a terminal and ``NO_COLOR`` is not set (to any
non-empty value, https://no-color.org); in a pipe, a log or under ``NO_COLOR`` a long run prints
nothing but its result. rich's Console already drops colour in the same cases.
"""

from __future__ import annotations

import os

from rich.console import Console

__all__ = ["progress_console"]


def progress_console() -> Console | None:
    """A stderr Console to show progress on, or None when there should be none."""
    console = Console(stderr=True)
    if not console.is_terminal or os.environ.get("NO_COLOR"):
        return None
    return console
