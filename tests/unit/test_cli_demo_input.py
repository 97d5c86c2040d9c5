"""`mission-planner demo` refuses bad input before it starts anything: one line, exit 2."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from mission_planner.cli import app
from mission_planner.loop.run import HORIZON_MAX_SPEED, simulator_speed
from protocol.scenarios import scenario_dir

SCENARIOS = scenario_dir()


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


@pytest.mark.parametrize(
    ("arguments", "noted"),
    [
        (["--scenario", "survey", "--speed", "max"], True),
        (["--scenario", "paper-single", "--mode", "horizon", "--speed", "max"], True),
        (["--scenario", "paper-single", "--speed", "max"], False),
        (["--scenario", "survey", "--speed", "50"], False),
    ],
    ids=["survey-max", "horizon-max", "static-max", "horizon-50x"],
)
def test_speed_max_in_horizon_mode_says_it_runs_at_20x(arguments, noted):
    # --duration 10 stops the run before anything starts, after the speed was settled.
    result = CliRunner().invoke(app, ["demo", *arguments, "--duration", "10"])
    assert result.exit_code == 2
    note = "horizon mode: --speed max runs the simulator at 20x, the fastest the daemon keeps"
    assert (note in result.stderr) is noted


def test_the_simulator_speed_of_the_demo() -> None:
    assert simulator_speed("max", "horizon") == "20" == f"{HORIZON_MAX_SPEED:g}"
    assert simulator_speed("max", "static") == "max"
    assert simulator_speed("7.5", "horizon") == "7.5"


def one_vessel_scenario(tmp_path, *, launch_std: bool) -> str:
    text = (SCENARIOS / "paper-multi.toml").read_text()
    text = text[: text.index('[[vessels]]\nid = "asv2"')] + text[text.index("[planner]") :]
    if launch_std:
        text = text.replace("[ekf]\n", "[ekf]\nlaunch_std = 5.0\n")
    path = tmp_path / "one.toml"
    path.write_text(text)
    return str(path)


def test_one_vessel_without_a_launch_fix_is_refused_naming_the_key(tmp_path):
    path = one_vessel_scenario(tmp_path, launch_std=False)
    result = CliRunner().invoke(app, ["demo", "--scenario", path, "--mode", "horizon"])
    assert result.exit_code == 2
    assert result.stderr.startswith(
        f"{path}: ekf.launch_std: the ranges of one vessel from where it waits never fix a position"
    )


def test_one_vessel_with_a_launch_fix_goes_on_to_the_run(tmp_path):
    path = one_vessel_scenario(tmp_path, launch_std=True)
    result = CliRunner().invoke(
        app, ["demo", "--scenario", path, "--mode", "horizon", "--duration", "10"]
    )
    assert result.exit_code == 2
    assert "launch_std" not in result.stderr
    assert "--duration 10 s leaves no time" in result.stderr
