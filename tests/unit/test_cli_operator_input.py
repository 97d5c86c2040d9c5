"""The operator commands refuse a duration that is no number of seconds before they open a
session: one line naming the option, exit 2 (NaN and -1 were reported as zenoh's errors)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from mission_planner.cli import app


@pytest.mark.parametrize(
    "arguments",
    [
        ["status", "--timeout", "nan"],
        ["status", "--timeout", "-1"],
        ["replan", "--timeout", "0"],
        ["pause", "--timeout", "inf"],
        ["watch", "--interval", "-1"],
        ["watch", "--duration", "-5"],
    ],
    ids=lambda arguments: " ".join(arguments),
)
def test_a_duration_that_is_no_number_of_seconds_is_bad_input(arguments):
    result = CliRunner().invoke(app, arguments)
    assert result.exit_code == 2
    assert f"Invalid value for '{arguments[1]}'" in result.output
    assert "is not a number of seconds above 0" in result.output
    assert "zenoh" not in result.output
