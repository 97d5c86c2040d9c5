"""`mission-planner serve` as a process, against scripted MAVLink vessels on UDP loopback and
estimates published on zenoh: the real path from the bus to MISSION_ACK."""

import contextlib
import json
import signal
import sqlite3

import pytest
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from typer.testing import CliRunner

from mission_planner.cli import app
from protocol import keys
from protocol.geo import Datum, enu2geodetic
from protocol.missions import deg_to_e7
from protocol.zenoh_config import zenoh_config
from tests.support.hosts import UdpVessel
from tests.support.net import wait_for

from .fakes import estimate_payload
from .serving import TARGETS, free_endpoint, scripted_vessels, serving, write_config

pytestmark = [pytest.mark.io, pytest.mark.timeout(180)]


def commands(vessel, command):
    return [m for m in vessel.received if m.get_type() == "COMMAND_LONG" and m.command == command]


def publish_until(session, targets, time_s, condition, timeout_s=30.0):
    """Publish the estimates every 0.2 s, as a tracker does, until ``condition`` holds."""

    def once():
        for target, (east, north) in targets.items():
            session.put(*estimate_payload(target, east, north, time_s=time_s))
        return condition()

    return wait_for(once, timeout_s=timeout_s, poll_s=0.2)


@pytest.fixture
def fleet_on_udp():
    vessels = scripted_vessels()
    with contextlib.ExitStack() as stack:
        hosts = {
            vessel_id: stack.enter_context(UdpVessel(vessel))
            for vessel_id, vessel in vessels.items()
        }
        yield vessels, hosts


def test_serve_plans_uploads_starts_replans_and_resumes_after_a_restart(tmp_path, fleet_on_udp):
    vessels, hosts = fleet_on_udp
    endpoint = free_endpoint()
    config = write_config(
        tmp_path / "planner.toml", {v: h.port for v, h in hosts.items()}, endpoint
    )
    log = tmp_path / "serve.log"
    with (
        serving(config, log) as process,
        zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session,
    ):
        # First plan: every vessel gets home + go-to-slot + hold-slot, is armed, started, set to AUTO.
        assert publish_until(
            session, TARGETS, 1.0, lambda: all(v.uploads_accepted == 1 for v in vessels.values())
        ), log.read_text()
        assert wait_for(
            lambda: all(commands(v, mavlink.MAV_CMD_DO_SET_MODE) for v in vessels.values())
        )
        for vessel in vessels.values():
            assert [item.command for item in vessel.missions[0]] == [16, 16, 17]
            assert commands(vessel, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)[0].param1 == 1
            current = commands(vessel, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT)[0]
            assert (current.param1, current.param2) == (1, 1)  # the first slot item, and reset
            assert commands(vessel, mavlink.MAV_CMD_DO_SET_MODE)[0].param2 == 10  # AUTO
            assert commands(vessel, mavlink.MAV_CMD_MISSION_START) == []

        status = CliRunner().invoke(app, ["status", "--json", "--connect", endpoint])
        assert status.exit_code == 0, status.stderr
        plan = json.loads(status.stdout)["plan"]
        assert plan["reason"] == "first plan"
        for slot in plan["slots"]:
            waypoint = vessels[slot["vessel"]].missions[0][1]
            assert (waypoint.lat, waypoint.lon) == pytest.approx(
                (slot["lat"], slot["lon"]), abs=1e-7
            )

        replan = CliRunner().invoke(
            app, ["replan", "--json", "--reason", "test", "--connect", endpoint]
        )
        assert replan.exit_code == 0, replan.stderr
        assert wait_for(lambda: all(v.uploads_accepted == 2 for v in vessels.values()))

        assert publish_until(
            session,
            {**TARGETS, "auv3": (5.0, 95.0)},
            41.0,  # 70 m north in 40 s: an AUV at 1.75 m/s
            lambda: all(v.uploads_accepted == 3 for v in vessels.values()),
        )
        process.send_signal(signal.SIGTERM)
        assert process.wait(30) == 0
    text = log.read_text()
    assert "Traceback" not in text
    assert "drift" in text

    with sqlite3.connect(tmp_path / "plans.sqlite") as db:
        results = db.execute("SELECT result, COUNT(*) FROM uploads GROUP BY result").fetchall()
    assert results == [("ok", 9)]

    # A restart reads its last plan, downloads the missions, finds them held: nothing is uploaded.
    with serving(config, log):
        assert wait_for(
            lambda: (
                sqlite3.connect(tmp_path / "plans.sqlite")
                .execute("SELECT COUNT(*) FROM uploads WHERE result = 'already_held'")
                .fetchone()[0]
                == 3
            ),
            timeout_s=30.0,
        ), log.read_text()
    assert all(v.uploads_accepted == 3 for v in vessels.values())


def test_serve_replans_without_a_vessel_that_falls_silent(tmp_path):
    vessels = scripted_vessels()
    endpoint = free_endpoint()
    with contextlib.ExitStack() as stack, contextlib.ExitStack() as silent:
        hosts = {
            vessel_id: (silent if vessel_id == "asv2" else stack).enter_context(UdpVessel(vessel))
            for vessel_id, vessel in vessels.items()
        }
        config = write_config(
            tmp_path / "planner.toml", {v: h.port for v, h in hosts.items()}, endpoint
        )
        with (
            serving(config, tmp_path / "serve.log"),
            zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session,
        ):
            assert publish_until(
                session,
                TARGETS,
                1.0,
                lambda: all(v.uploads_accepted == 1 for v in vessels.values()),
            )
            silent.close()  # asv2's host stops: no more heartbeats
            assert wait_for(lambda: vessels["asv1"].uploads_accepted == 2, timeout_s=30.0)
            status = json.loads(
                CliRunner().invoke(app, ["status", "--json", "--connect", endpoint]).stdout
            )
            assert [s["vessel"] for s in status["plan"]["slots"]] == ["asv1", "asv3"]
            assert "lost asv2" in status["plan"]["reason"]
            assert vessels["asv2"].uploads_accepted == 1


def test_serve_takes_a_targets_estimates_from_its_mavlink_over_zenoh(tmp_path, fleet_on_udp):
    """A [[targets]] entry with zenoh_prefix and sysid: an ArduSub-like vehicle whose MAVLink
    comes over zenoh (BlueOS's mavlink-server) is an estimate like those from the bus."""
    _, hosts = fleet_on_udp
    endpoint = free_endpoint()
    prefix = "auvloc/rovs/rov1"
    config = write_config(
        tmp_path / "planner.toml",
        {v: h.port for v, h in hosts.items()},
        endpoint,
        targets={"auv1": {"zenoh_prefix": prefix, "sysid": 7, "std": 1.5}},
    )
    east, north = 12.0, -30.0
    lat, lon = enu2geodetic(east, north, Datum(47.0, 8.0))
    sub = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    frame = mavlink.MAVLink_global_position_int_message(
        0, deg_to_e7(float(lat)), deg_to_e7(float(lon)), -45_000, -45_000, 0, 0, 0, 0
    ).pack(sub)
    others = {target: TARGETS[target] for target in ("auv2", "auv3")}
    log = tmp_path / "serve.log"
    with (
        serving(config, log),
        zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session,
    ):

        def estimated() -> bool:
            session.put(keys.mavlink_raw_out(prefix), frame)
            result = CliRunner().invoke(app, ["status", "--json", "--connect", endpoint])
            if result.exit_code != 0:
                return False
            status = json.loads(result.stdout)
            target = next(t for t in status["targets"] if t["target"] == "auv1")
            return target["east"] is not None and status["plan"] is not None

        assert publish_until(session, others, 1.0, estimated), log.read_text()
        status = json.loads(
            CliRunner().invoke(app, ["status", "--json", "--connect", endpoint]).stdout
        )
    target = next(t for t in status["targets"] if t["target"] == "auv1")
    assert (target["east"], target["north"]) == pytest.approx((east, north), abs=0.02)
    assert status["rejected"]["total"] == 0


@pytest.mark.io
def test_a_listen_endpoint_in_use_is_one_line_without_zenohs_source_locations(tmp_path):
    endpoint = free_endpoint()
    config = write_config(tmp_path / "planner.toml", {"asv1": 9, "asv2": 10}, endpoint)
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])):  # the port taken
        result = CliRunner().invoke(app, ["serve", "--config", str(config)])
    assert result.exit_code == 1
    assert result.stderr.startswith("mission-planner serve: ")
    assert "Address already in use" in result.stderr
    assert ".rs" not in result.stderr and result.stderr.count("\n") == 1


def test_a_connect_endpoint_nobody_listens_on_is_logged_and_the_daemon_goes_on(
    tmp_path, fleet_on_udp
):
    _, hosts = fleet_on_udp
    dead = free_endpoint()
    config = write_config(
        tmp_path / "planner.toml",
        {v: h.port for v, h in hosts.items()},
        free_endpoint(),
        connect=[dead],
    )
    log = tmp_path / "serve.log"
    with serving(config, log) as process:
        assert wait_for(lambda: "planner up" in log.read_text(), timeout_s=30.0), log.read_text()
        assert process.poll() is None
    assert f"zenoh: reached none of {dead}: going on, and joining them when they come up" in (
        log.read_text()
    )
