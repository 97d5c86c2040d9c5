"""The installed commands from an empty directory: built-in names, --version, the whole CLI surface.

Every command runs as its console script, in a fresh empty directory (nothing of the checkout
beside it), with its output in a pipe: it must find its scenarios in the package, write nothing
where it runs unless asked, keep stderr free of progress, and print JSON that any parser reads.
"""

from __future__ import annotations

import gc
import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from mission_planner.cli import _load_config
from mission_planner.cli import main as planner_main
from mission_planner.service.config import ConfigError
from protocol.scenario import load_scenario
from protocol.scenarios import builtin_files, resolve_scenario, scenario_dir
from sim.cli import main as sim_main
from tests.support.net import LOOPBACK, free_port

BIN = Path(sys.executable).parent
BUILTIN_SCENARIOS = {
    "paper-single",
    "paper-multi",
    "paper-section5",
    "fleet-10x10",
    "survey",
    "single-beacon",
}


def run(tmp_path: Path, command: str, *arguments: str, timeout: float = 300.0):
    return subprocess.run(
        [str(BIN / command), *arguments],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        stdin=subprocess.DEVNULL,
    )


def strict_json(text: str) -> dict:
    """The one JSON object of ``text``; NaN or Infinity in it is an error, as for any parser."""

    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not JSON")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.io
@pytest.mark.parametrize("command", ["mission-planner", "mission-sim"])
def test_version(tmp_path, command):
    result = run(tmp_path, command, "--version")
    assert result.returncode == 0, result.stderr
    assert result.stdout == f"{command} {version('auvloc')}\n"


@pytest.mark.parametrize("main", [planner_main, sim_main], ids=["mission-planner", "mission-sim"])
def test_a_command_freezes_the_heap_on_its_way_out(main, monkeypatch):
    """So that the interpreter's last garbage collection skips what the imports made (60-70 ms
    of each command's exit): protocol.console.run_app."""
    monkeypatch.setattr(sys, "argv", ["command", "--version"])
    frozen = gc.get_freeze_count()
    try:
        with pytest.raises(SystemExit) as exited:
            main()
        assert exited.value.code == 0
        assert gc.get_freeze_count() > frozen
    finally:
        gc.unfreeze()


@pytest.mark.io
def test_the_built_in_scenarios_are_listed_and_exported(tmp_path):
    assert {builtin.name for builtin in builtin_files()} == BUILTIN_SCENARIOS
    listed = run(tmp_path, "mission-planner", "scenarios")
    assert listed.returncode == 0, listed.stderr
    for name in [*BUILTIN_SCENARIOS, "paper-multi-planner"]:
        assert name in listed.stdout

    exported = run(tmp_path, "mission-planner", "scenarios", "export", "paper-multi", "mine")
    assert exported.returncode == 0, exported.stderr
    path = tmp_path / "mine" / "paper-multi.toml"
    assert path.read_text() == (scenario_dir() / "paper-multi.toml").read_text()
    assert load_scenario(path).vessels[0].id == "asv1"
    again = run(tmp_path, "mission-planner", "scenarios", "export", "paper-multi", "mine")
    assert again.returncode == 2
    assert (
        again.stderr
        == f"{Path('mine') / 'paper-multi.toml'}: exists already; remove it or choose another directory\n"
    )
    unknown = run(tmp_path, "mission-planner", "scenarios", "export", "paper-triple", "mine")
    assert unknown.returncode == 2
    assert "paper-triple: not a built-in scenario or config (fleet-10x10, " in unknown.stderr


def test_a_path_that_exists_is_a_path_before_a_built_in_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_scenario("paper-multi") == scenario_dir() / "paper-multi.toml"
    assert resolve_scenario("paper-multi.toml") == scenario_dir() / "paper-multi.toml"
    (tmp_path / "paper-multi").write_text("[datum]\n")
    assert resolve_scenario("paper-multi") == Path("paper-multi")
    assert resolve_scenario("elsewhere/paper-single") == Path("elsewhere/paper-single")


def test_the_built_in_planner_config_keeps_its_plan_log_where_it_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = _load_config("paper-multi-planner")
    assert Path(config.log.plan_log) == tmp_path / "planner.sqlite"
    assert [vessel.id for vessel in config.vessels] == ["asv1", "asv2", "asv3"]


def test_a_config_that_is_neither_a_file_nor_a_built_in_lists_the_built_ins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as raised:
        _load_config("paper-multi-plann")  # a typo of paper-multi-planner
    assert str(raised.value) == (
        "paper-multi-plann: (file): no such file, nor a built-in config (paper-multi-planner)"
    )


@pytest.mark.io
def test_the_whole_cli_surface_from_an_empty_directory(tmp_path):
    plan = run(tmp_path, "mission-planner", "plan", "paper-multi", "--json")
    assert plan.returncode == 0, plan.stderr
    assert len(strict_json(plan.stdout)["slots"]) == 3

    missing = run(tmp_path, "mission-planner", "plan", "paper-triple")
    assert missing.returncode == 2
    assert missing.stderr.startswith("paper-triple: (file): no such file, nor a built-in scenario")

    demo = run(
        tmp_path, "mission-planner", "demo", "--scenario", "paper-single",
        "--duration", "120", "--speed", "max", "--json",
    )  # fmt: skip
    assert demo.returncode == 0, demo.stderr
    summary = strict_json(demo.stdout)
    assert summary["objective_after"] > summary["objective_before"]
    assert summary["error_before"] is not None and summary["window_before"] == [40.0, 60.0]
    assert demo.stderr == ""  # no progress in a pipe

    listen = f"tcp/{LOOPBACK}:{free_port()}"
    sim = run(
        tmp_path, "mission-sim", "run", "paper-single",
        "--duration", "30", "--speed", "max", "--listen", listen,
    )  # fmt: skip
    assert sim.returncode == 0, sim.stderr
    assert sim.stderr == ""

    study = run(
        tmp_path, "mission-sim", "montecarlo", "paper-multi",
        "--runs", "5", "--duration", "100", "--random-formations", "2", "--json",
    )  # fmt: skip
    assert study.returncode == 0, study.stderr
    document = strict_json(study.stdout)
    assert document["runs"] == 5 and document["formations"][0]["name"] == "optimal"
    assert study.stderr == ""

    assert list(tmp_path.iterdir()) == []  # nothing written where they ran
