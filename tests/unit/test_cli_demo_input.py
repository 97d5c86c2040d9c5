"""`mission-planner demo` refuses bad input before it starts anything: one line, exit 2."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from mission_planner.cli import app


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--speed", "nan"], "--speed: 'nan' is not a positive number or max"),
        (["--speed", "inf"], "--speed: 'inf' is not a positive number or max"),
        (["--speed", "-2"], "--speed: '-2' is not a positive number or max"),
        (["--duration", "nan"], "--duration: nan is not a number of sim seconds"),
        (["--duration", "inf"], "--duration: inf is not a number of sim seconds"),
        (["--duration", "10"], "--duration 10 s leaves no time to re-place the fleet"),
        (["--work-dir", "{file}"], "exists and is not a directory"),
        (["--plot", "{dir}/demo.txt"], "'.txt' is no figure format matplotlib writes"),
    ],
    ids=[
        "speed-nan",
        "speed-inf",
        "speed-negative",
        "duration-nan",
        "duration-inf",
        "duration-short",
        "work-dir-file",
        "plot-format",
    ],
)
def test_bad_input_is_refused_before_the_loop_starts(arguments, message, tmp_path):
    (tmp_path / "a-file").write_text("")
    arguments = [a.format(file=tmp_path / "a-file", dir=tmp_path) for a in arguments]
    result = CliRunner().invoke(app, ["demo", "--scenario", "paper-single", *arguments])
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.replace("│", " ").split())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # nothing written
