"""docker-compose.yml and the Dockerfile, checked by reading them (no Docker engine here)."""

import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from mission_planner.cli import app as planner_app
from mission_planner.service.config import load_config
from protocol.scenario import load_scenario
from sim.cli import app as sim_app

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
APPS = {"mission-planner": planner_app, "mission-sim": sim_app}


def mounts(service):
    """Container path -> host path of a service's bind mounts."""
    result = {}
    for volume in COMPOSE["services"][service].get("volumes", []):
        source, target, *_ = volume.split(":")
        if source.startswith((".", "/")):
            result[target] = ROOT / source
    return result


def test_router_image_matches_the_zenoh_python_package():
    image = COMPOSE["services"]["zenohd"]["image"]
    assert image == f"eclipse/zenoh:{version('eclipse-zenoh')}"
    assert "--no-multicast-scouting" in COMPOSE["services"]["zenohd"]["command"]


@pytest.mark.parametrize("service", ["sim", "planner"])
def test_service_commands_are_real_console_scripts_and_subcommands(service):
    command = COMPOSE["services"][service]["command"]
    assert command[0] in SCRIPTS
    result = CliRunner().invoke(APPS[command[0]], [command[1], "--help"])
    assert result.exit_code == 0, result.output
    for option in (arg for arg in command[2:] if arg.startswith("--")):
        assert option in result.output, f"{command[0]} {command[1]} has no option {option}"


@pytest.mark.parametrize("service", ["sim", "planner"])
def test_services_join_the_router(service):
    command = COMPOSE["services"][service]["command"]
    assert command[command.index("--connect") + 1] == "tcp/zenohd:7447"
    assert "zenohd" in COMPOSE["services"][service]["depends_on"]


def test_mounted_scenario_exists_and_validates():
    command = COMPOSE["services"]["sim"]["command"]
    scenario_path = mounts("sim")[command[2]]
    scenario = load_scenario(scenario_path)
    assert all(vessel.mavlink_zenoh for vessel in scenario.vessels)


def test_mounted_planner_config_exists_validates_and_matches_the_scenario():
    command = COMPOSE["services"]["planner"]["command"]
    config = load_config(mounts("planner")[command[command.index("--config") + 1]])
    scenario = load_scenario(mounts("sim")[COMPOSE["services"]["sim"]["command"][2]])
    assert [(v.id, v.sysid) for v in config.vessels] == [(v.id, v.sysid) for v in scenario.vessels]
    assert all(v.zenoh_prefix == f"auvloc/vessels/{v.id}" for v in config.vessels)
    assert [t.id for t in config.targets] == [t.id for t in scenario.targets]
    assert config.log.plan_log.startswith("/var/lib/auvloc/")


def test_dockerfile_installs_the_project_on_python_3_11():
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert dockerfile.splitlines()[1].startswith("FROM python:3.11")
    for package in ("protocol", "mission_planner", "sim"):
        assert f"COPY {package} ./{package}" in dockerfile
    assert "pip install --no-cache-dir ." in dockerfile
