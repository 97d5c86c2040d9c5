"""docker-compose.yml and the Dockerfile, checked by reading them (no Docker engine here)."""

import json
import shutil
import tomllib
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from mission_planner.cli import app as planner_app
from mission_planner.service.config import load_config, parse_config
from protocol.scenario import load_scenario, parse_scenario, read_toml
from protocol.zenoh_config import ZenohConfigError, session_endpoints, zenoh_config
from sim.cli import app as sim_app

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
APPS = {"mission-planner": planner_app, "mission-sim": sim_app}
LOCKED = dict(
    line.split("==")
    for line in (ROOT / "requirements.lock").read_text().splitlines()
    if "==" in line
)


def mounts(service):
    """Container path -> host path of a service's bind mounts."""
    result = {}
    for volume in COMPOSE["services"][service].get("volumes", []):
        source, target, *_ = volume.split(":")
        if source.startswith((".", "/")):
            result[target] = ROOT / source
    return result


def test_router_image_matches_the_zenoh_python_package():
    # The image's package, pinned by the lock (the Dockerfile installs with -c requirements.lock),
    # not the one of the environment the tests run in, which may be any version pyproject allows.
    image = COMPOSE["services"]["zenohd"]["image"]
    assert image == f"eclipse/zenoh:{LOCKED['eclipse-zenoh']}"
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
    assert "COPY pyproject.toml README.md requirements.lock ./" in dockerfile
    assert "pip install --no-cache-dir -c requirements.lock ." in dockerfile


def test_the_image_gets_the_zenoh_of_the_router_image():
    # Without the lock the image took the newest eclipse-zenoh 1.x, whatever the router's.
    pinned = [
        line.split("==")[1].split()[0]
        for line in (ROOT / "requirements.lock").read_text().splitlines()
        if line.startswith("eclipse-zenoh==")
    ]
    assert pinned == [COMPOSE["services"]["zenohd"]["image"].split(":")[1]]


SECURE = yaml.safe_load((ROOT / "docker-compose.secure.yml").read_text())
SECURE_DIR = ROOT / "configs" / "secure"


def secure_mounts(service):
    result = {}
    for volume in SECURE["services"][service].get("volumes", []):
        source, target, *_ = volume.split(":")
        if source.startswith((".", "/")):
            result[target] = ROOT / source
    return result


def in_container(service, path):
    """The host file behind a container path of a bind-mounted file or directory."""
    for target, source in secure_mounts(service).items():
        if path == target:
            return source
        if path.startswith(target + "/"):
            return source / path[len(target) + 1 :]
    raise AssertionError(f"{service}: {path} is not mounted")


# What each service's configs name under secrets/ (the client configs name "ca.pem" beside them).
OWN_SECRETS = {
    "zenohd": {"router.pem", "router-key.pem", "users.txt"},
    "sim": {"sim.json5", "ca.pem", "asv1.key", "asv2.key", "asv3.key"},
    "planner": {"planner.json5", "ca.pem", "asv1.key", "asv2.key", "asv3.key"},
}


@pytest.mark.parametrize("service", sorted(OWN_SECRETS))
def test_each_secure_service_mounts_its_own_secrets_and_no_other(service):
    # The whole of configs/secure was mounted everywhere: the sim could read the planner's and
    # the operator's passwords (and act as them on the bus) and the CA's private key.
    secrets = SECURE_DIR / "secrets"
    mounted = secure_mounts(service).items()
    assert all(source.parent == secrets or source.is_file() for _, source in mounted), mounted
    own = {source.name for _, source in mounted if source.parent == secrets}
    assert own == OWN_SECRETS[service]
    for target, source in mounted:  # each where its config names it, relative to /config/secure
        assert target == "/config/secure/" + str(source.relative_to(SECURE_DIR))
    assert SECURE["services"][service]["restart"] == "unless-stopped"


def test_the_secure_configs_name_the_secrets_their_services_mount():
    scenario = parse_scenario(read_toml(SECURE_DIR / "scenario.toml"))
    config = parse_config(read_toml(SECURE_DIR / "planner.toml"))
    for service, named in (
        ("sim", [scenario.zenoh.config_file, *(v.signing_key for v in scenario.vessels)]),
        ("planner", [config.zenoh.config_file, *(v.signing_key for v in config.vessels)]),
    ):
        assert {Path(path).name for path in named} | {"ca.pem"} == OWN_SECRETS[service]
    script = (SECURE_DIR / "make-secrets.sh").read_text()
    assert 'root_ca_certificate: "ca.pem"' in script  # beside the client config, in secrets/


def router_config(tmp_path):
    """The secure router's config as zenoh reads it, once make-secrets.sh has made its files
    (stand-ins here: a zenoh config naming a file that is not there is refused)."""
    made = tmp_path / "secure"
    shutil.copytree(SECURE_DIR, made, ignore=shutil.ignore_patterns("secrets"))
    (made / "secrets").mkdir()
    for name in ("router-key.pem", "router.pem", "users.txt"):
        (made / "secrets" / name).write_text("made by make-secrets.sh\n")
    return zenoh_config(config_file=made / "router.json5")


def test_the_secure_router_is_zenohd_on_tls_with_its_files_under_its_working_dir(tmp_path):
    router = SECURE["services"]["zenohd"]
    assert router["image"] == COMPOSE["services"]["zenohd"]["image"]
    assert router["command"][0] == "-c"
    config_path = in_container("zenohd", router["command"][1])
    assert config_path == SECURE_DIR / "router.json5"
    assert in_container("zenohd", router["working_dir"] + "/router.json5") == config_path
    conf = router_config(tmp_path)
    assert session_endpoints(conf) == ("router", ["tls/0.0.0.0:7447"], [])
    assert router["ports"] == ["7447:7447"]
    script = (SECURE_DIR / "make-secrets.sh").read_text()
    text = config_path.read_text()
    for name in ("router-key.pem", "router.pem", "users.txt"):
        assert f'"secrets/{name}"' in text
        assert f'"$dir/{name}"' in script
    assert json.loads(conf.get_json("access_control/enabled")) is True
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"


def test_the_secure_router_config_before_make_secrets_names_the_file_it_lacks(tmp_path):
    shutil.copy(SECURE_DIR / "router.json5", tmp_path)
    with pytest.raises(ZenohConfigError, match=r"router.json5: transport/link/tls/\w+: no such"):
        zenoh_config(config_file=tmp_path / "router.json5")


def test_every_acl_identity_is_made_by_the_secrets_script(tmp_path):
    conf = router_config(tmp_path)
    subjects = json.loads(conf.get_json("access_control/subjects"))
    users = {user for subject in subjects for user in subject["usernames"]}
    roles = set(
        (SECURE_DIR / "make-secrets.sh").read_text().split("for role in ")[1].split(";")[0].split()
    )
    assert users == roles == {"planner", "operator", "sim", "tracker", "vessel"}


@pytest.mark.parametrize("service", ["sim", "planner"])
def test_secure_services_are_real_commands_on_the_tls_router(service):
    command = SECURE["services"][service]["command"]
    result = CliRunner().invoke(APPS[command[0]], [command[1], "--help"])
    assert result.exit_code == 0, result.output
    for option in (arg for arg in command[2:] if arg.startswith("--")):
        assert option in result.output
    assert command[command.index("--connect") + 1] == "tls/zenohd:7447"


def test_secure_configs_validate_and_sign_every_vessel_with_the_same_keys():
    sim_command = SECURE["services"]["sim"]["command"]
    planner_command = SECURE["services"]["planner"]["command"]
    scenario_path = in_container("sim", sim_command[2])
    config_path = in_container("planner", planner_command[planner_command.index("--config") + 1])
    # Read without the secrets (make-secrets.sh makes them; they are not in the repository).
    scenario = parse_scenario(read_toml(scenario_path))
    config = parse_config(read_toml(config_path))
    assert scenario.zenoh.config_file == "secrets/sim.json5"
    assert config.zenoh.config_file == "secrets/planner.json5"
    assert [(v.id, v.sysid, v.signing_key) for v in scenario.vessels] == [
        (v.id, v.sysid, v.signing_key) for v in config.vessels
    ]
    assert all(v.mavlink_zenoh for v in scenario.vessels)
    assert all(
        v.require_signed and v.zenoh_prefix == f"auvloc/vessels/{v.id}" for v in config.vessels
    )
    script = (SECURE_DIR / "make-secrets.sh").read_text()
    assert "for vessel in " + " ".join(v.id for v in config.vessels) + ";" in script
    assert config.log.plan_log.startswith("/var/lib/auvloc/")
