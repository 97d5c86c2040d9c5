"""The console scripts' entry: a command line imported, then run, with Ctrl-C at any moment a
quiet exit 130, as typer gives once the command runs.

Importing a command line (numpy, scipy, pydantic's models, pymavlink's dialect) takes a few tenths
of a second, and an interrupt then would otherwise end in the interpreter's traceback. Only the
standard library is imported here, so that the window before the guard is as short as it can be.
"""

from __future__ import annotations

import importlib

__all__ = ["INTERRUPTED", "launch"]

INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT), typer's and the shells' convention."""


def launch(module: str) -> None:
    """Import ``module`` and call its ``main()``; Ctrl-C during either exits 130 with no traceback."""
    try:
        importlib.import_module(module).main()
    except KeyboardInterrupt:
        raise SystemExit(INTERRUPTED) from None
