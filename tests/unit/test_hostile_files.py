"""Hostile files through every command that reads one: exit 2, one line naming the file, no
traceback, no hang (a FIFO with no writer, /dev/zero, a file of 5 MiB, TOML nested 500 deep)."""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mission_planner.cli import app as planner_app
from protocol.missions import write_qgc_plan
from sim.cli import app as sim_app
from tests.support.missions import mission

ROOT = Path(__file__).resolve().parents[2]
MULTI = ROOT / "protocol" / "scenarios" / "paper-multi.toml"
PLANNER = ROOT / "mission_planner" / "configs" / "paper-multi-planner.toml"

pytestmark = pytest.mark.timeout(10)


def hostile(kind: str, directory: Path) -> Path:
    """A file (or something in its place) of one hostile kind."""
    path = directory / f"hostile-{kind}"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    elif kind == "dev-zero":
        return Path("/dev/zero")
    elif kind == "dev-null":
        return Path("/dev/null")
    elif kind == "oversize":
        with path.open("wb") as handle:
            handle.truncate(5 * 1024 * 1024)  # sparse: 5 MiB of zeros, nothing written
    elif kind == "not-utf8":
        path.write_bytes(b"[datum]\nlat = 47.0 # \xff\xfe\xfd\n")
    elif kind == "deep-toml":
        path.write_text("a = " + "[" * 500 + "]" * 500 + "\n")
    elif kind == "deep-json":
        path.write_text("{" + '"a": [' * 200_000 + "]" * 200_000 + "}")
    elif kind == "missing":
        pass
    return path


KINDS = ["fifo", "directory", "dev-zero", "dev-null", "oversize", "not-utf8", "deep-toml",
         "deep-json", "missing"]  # fmt: skip


@pytest.fixture
def files(tmp_path):
    plan = tmp_path / "asv1.plan"
    write_qgc_plan(plan, mission(), home=(47.0, 8.0, 0.0))
    return {"plan": plan, "dir": tmp_path}


def commands(path: Path, files: dict) -> dict[str, tuple]:
    """Every command line that reads a file, with ``path`` in that file's place."""
    plan = files["plan"]
    return {
        "plan": (planner_app, ["plan", path]),
        "serve --config": (planner_app, ["serve", "--config", path]),
        "serve --zenoh-config": (
            planner_app,
            ["serve", "--config", PLANNER, "--zenoh-config", path],
        ),
        "status --zenoh-config": (planner_app, ["status", "--zenoh-config", path]),
        "replan --zenoh-config": (planner_app, ["replan", "--zenoh-config", path]),
        "router --zenoh-config": (planner_app, ["router", "--zenoh-config", path]),
        "upload --plan": (planner_app, ["upload", "--to", "udpout:127.0.0.1:9", "--plan", path]),
        "upload --wpl": (planner_app, ["upload", "--to", "udpout:127.0.0.1:9", "--wpl", path]),
        "upload --signing-key": (
            planner_app,
            ["upload", "--to", "udpout:127.0.0.1:9", "--plan", plan, "--signing-key", path],
        ),
        "upload --zenoh-config": (
            planner_app,
            ["upload", "--to", "zenoh:auvloc/vessels/asv1", "--plan", plan, "--zenoh-config", path],
        ),
        "sim run": (sim_app, ["run", path, "--duration", "1"]),
        "sim run --zenoh-config": (sim_app, ["run", MULTI, "--zenoh-config", path]),
        "montecarlo": (sim_app, ["montecarlo", path]),
        "montecarlo --formations": (sim_app, ["montecarlo", MULTI, "--formations", path]),
    }


COMMANDS = list(commands(Path("x"), {"plan": Path("p"), "dir": Path(".")}))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("command", COMMANDS)
def test_a_hostile_file_is_one_line_and_exit_2(command, kind, files):
    path = hostile(kind, files["dir"])
    app, arguments = commands(path, files)[command]

    result = CliRunner().invoke(app, [str(argument) for argument in arguments])

    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert str(path) in lines[0] or path.name in lines[0], lines[0]


def hostile_reference(kind: str, directory: Path, table: str, key: str) -> Path:
    """paper-multi with its [table] key (a file name) pointing at a hostile file."""
    target = hostile(kind, directory)
    text = MULTI.read_text()
    if table == "zenoh":
        text += f'\n[zenoh]\nconfig_file = "{target}"\n'
    else:
        text = text.replace(
            'id = "asv1"\nsysid = 1\n', f'id = "asv1"\nsysid = 1\n{key} = "{target}"\n'
        )
    path = directory / "scenario.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "oversize", "directory", "deep-json"])
@pytest.mark.parametrize(("table", "key"), [("vessels", "signing_key"), ("zenoh", "config_file")])
def test_a_file_named_inside_a_scenario_is_refused_alike(kind, table, key, tmp_path):
    scenario = hostile_reference(kind, tmp_path, table, key)

    result = CliRunner().invoke(sim_app, ["run", str(scenario), "--duration", "1"])

    assert result.exit_code == 2, (result.output, result.exception)
    assert "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr


@pytest.mark.parametrize(
    ("plan_log", "expected"),
    [
        ("directory", "is a directory"),
        ("/dev/null", "is not a regular file"),
    ],
)
def test_a_plan_log_that_is_no_file_is_refused_by_the_config(plan_log, expected, tmp_path):
    config = tmp_path / "planner.toml"
    shutil.copy(PLANNER, config)
    if plan_log == "directory":
        (tmp_path / "directory").mkdir()
    config.write_text(
        re.sub(r"(?m)^plan_log = .*$", f'plan_log = "{plan_log}"', config.read_text())
    )

    result = CliRunner().invoke(planner_app, ["serve", "--config", str(config)])

    assert result.exit_code == 2
    assert f"log.plan_log: {Path(tmp_path / plan_log).resolve()} {expected}" in result.stderr
