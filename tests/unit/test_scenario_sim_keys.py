"""The scenario keys the simulator adds (vessel MAVLink, signing, radii) and the zenoh Config."""

import copy
import json
import tomllib
from pathlib import Path

import pytest
import tomli_w

from protocol.scenario import ScenarioError, load_scenario, parse_scenario, read_signing_key
from protocol.scenarios import scenario_dir
from protocol.zenoh_config import session_identity, zenoh_config

SCENARIOS = scenario_dir()
BASE = tomllib.loads((SCENARIOS / "paper-multi.toml").read_text())


def write_scenario(directory: Path, data: dict) -> Path:
    path = directory / "scenario.toml"
    path.write_text(
        tomli_w.dumps({table: data[table] for table in ("datum", "noise", "targets", "vessels")})
    )
    return path


def test_vessel_defaults_match_ardupilot_parameters():
    vessel = parse_scenario(BASE).vessels[0]
    assert (vessel.loiter_radius, vessel.waypoint_radius) == (2.0, 2.0)
    assert vessel.mavlink_zenoh is False and vessel.signing_key is None


def test_two_vessels_on_one_mavlink_endpoint_are_refused():
    data = copy.deepcopy(BASE)
    data["vessels"][0]["mavlink"] = "udpin:127.0.0.1:14561"
    data["vessels"][2]["mavlink"] = "udpin:127.0.0.1:14561"
    with pytest.raises(ScenarioError, match=r"vessels\[2\]\.mavlink: duplicate mavlink"):
        parse_scenario(data)


def test_signing_key_is_resolved_against_the_scenario_file(tmp_path):
    (tmp_path / "keys").mkdir()
    (tmp_path / "keys" / "asv1.key").write_bytes(bytes(range(32)))
    data = copy.deepcopy(BASE)
    data["vessels"][0]["signing_key"] = "keys/asv1.key"
    scenario = load_scenario(write_scenario(tmp_path, data))
    key_path = Path(scenario.vessels[0].signing_key)
    assert key_path.is_absolute()
    assert read_signing_key(key_path) == bytes(range(32))


@pytest.mark.parametrize(
    ("content", "message"),
    [(None, "no such file"), (b"short", "holds 5 bytes, a signing key is 32")],
    ids=["missing", "wrong-size"],
)
def test_a_bad_signing_key_names_the_vessel(tmp_path, content, message):
    if content is not None:
        (tmp_path / "asv2.key").write_bytes(content)
    data = copy.deepcopy(BASE)
    data["vessels"][1]["signing_key"] = "asv2.key"
    with pytest.raises(ScenarioError, match=rf"vessels\[1\]\.signing_key: .*{message}"):
        load_scenario(write_scenario(tmp_path, data))


def test_zenoh_config_has_exactly_the_endpoints_and_no_multicast():
    conf = zenoh_config(mode="peer", listen=["tcp/127.0.0.1:7447"], connect=["tcp/127.0.0.1:7448"])
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7448"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("mode")) == "peer"


def test_zenoh_config_turns_shared_memory_off_even_when_the_file_turns_it_on(tmp_path):
    (tmp_path / "zenoh.json5").write_text("{ transport: { shared_memory: { enabled: true } } }")
    for conf in (zenoh_config(), zenoh_config(config_file=tmp_path / "zenoh.json5")):
        assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"listen": ["127.0.0.1:7447"]}, "'127.0.0.1:7447' is not <protocol>/<address>"),
        ({"connect": ["tcp/127.0.0.1:1", "nonsense"]}, "'nonsense' is not"),
        ({"mode": "server"}, "mode 'server' is not one of peer, client, router"),
    ],
    ids=["listen-without-protocol", "connect-second-bad", "bad-mode"],
)
def test_zenoh_config_refuses_bad_input_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        zenoh_config(**kwargs)


@pytest.mark.parametrize(
    ("transport", "identity"),
    [
        ('auth: { usrpwd: { user: "tracker", password: "x" } }', "user tracker"),
        (
            'link: { tls: { enable_mtls: true, connect_certificate: "operator.pem",'
            ' connect_private_key: "operator-key.pem" } }',
            "the certificate operator.pem",
        ),
        ('link: { tls: { root_ca_certificate: "ca.pem" } }', None),  # TLS, but anonymous
    ],
    ids=["user-password", "mutual-tls", "server-tls-only"],
)
def test_the_identity_a_session_authenticates_as(tmp_path, transport, identity):
    for name in ("operator.pem", "operator-key.pem", "ca.pem"):
        (tmp_path / name).write_text("made by make-secrets.sh\n")
    (tmp_path / "zenoh.json5").write_text(f'{{ mode: "client", transport: {{ {transport} }} }}')
    assert session_identity(zenoh_config(config_file=tmp_path / "zenoh.json5")) == identity
    assert session_identity(zenoh_config(mode="client")) is None
