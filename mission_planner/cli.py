"""`mission-planner`: the operator's command line."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="mission-planner",
    help="Place surface vessels where acoustic ranging locates the AUVs best, and send them there.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def main() -> None:
    """Console-script entry point."""
    app()
