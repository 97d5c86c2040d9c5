"""`mission-planner upload`: against a scripted vessel on 127.0.0.1, and every bad input."""

from __future__ import annotations

from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from typer.testing import CliRunner

from mission_planner.cli import app
from protocol.missions import write_qgc_plan, write_wpl
from tests.support.hosts import UdpVessel
from tests.support.missions import mission
from tests.support.net import free_port
from tests.support.vessel import ScriptedVessel

HOME = (47.0, 8.0, 0.0)
KEY = bytes(range(7, 39))


def invoke(*arguments: object):
    return CliRunner().invoke(app, ["upload", *map(str, arguments)])


@pytest.fixture
def plan_file(tmp_path: Path) -> Path:
    path = tmp_path / "asv1.plan"
    write_qgc_plan(path, mission(), home=HOME)
    return path


@pytest.fixture
def wpl_file(tmp_path: Path) -> Path:
    path = tmp_path / "asv1.waypoints"
    write_wpl(path, mission(), home=HOME)
    return path


def holds_the_file(vessel: ScriptedVessel) -> bool:
    stored = vessel.missions[0]
    items = mission()
    return len(stored) == len(items) + 1 and all(
        a.same_as(b) for a, b in zip(items, stored[1:], strict=True)
    )


@pytest.mark.io
@pytest.mark.parametrize("kind", ["--plan", "--wpl"], ids=["plan", "wpl"])
def test_uploads_a_mission_file_and_exits_0(kind, plan_file, wpl_file):
    vessel = ScriptedVessel()
    path = plan_file if kind == "--plan" else wpl_file
    with UdpVessel(vessel) as host:
        result = invoke("--to", f"udpout:127.0.0.1:{host.port}", kind, path)

    assert result.exit_code == 0, result.stderr
    assert holds_the_file(vessel)
    assert result.stdout == ""
    assert result.stderr == "system 1 accepted 10 items after the home placeholder\n"


@pytest.mark.io
def test_verify_and_start(plan_file):
    vessel = ScriptedVessel(system_id=7)
    with UdpVessel(vessel) as host:
        result = invoke(
            "--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file, "--sysid", 7,
            "--verify", "--start",
        )  # fmt: skip

    assert result.exit_code == 0, result.stderr
    assert result.stderr == (
        "system 7 accepted 10 items after the home placeholder, downloaded back and identical, "
        "mission started (the vessel is disarmed: it will not move until armed; --arm)\n"
    )
    assert vessel.custom_mode == 10  # AUTO
    assert [m.command for m in vessel.received if m.get_type() == "COMMAND_LONG"] == [
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
        mavlink.MAV_CMD_DO_SET_MODE,
    ]
    assert vessel.current_seq == 1 and not vessel.armed


@pytest.mark.io
def test_start_with_arm_arms_a_disarmed_vessel_first(plan_file):
    vessel = ScriptedVessel()
    with UdpVessel(vessel) as host:
        result = invoke(
            "--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file, "--start", "--arm"
        )  # fmt: skip

    assert result.exit_code == 0, result.stderr
    assert (
        result.stderr == "system 1 accepted 10 items after the home placeholder, mission started\n"
    )
    assert vessel.armed and vessel.custom_mode == 10
    assert [m.command for m in vessel.received if m.get_type() == "COMMAND_LONG"] == [
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
        mavlink.MAV_CMD_DO_SET_MODE,
    ]


@pytest.mark.io
def test_signing_key_from_a_file(plan_file, tmp_path):
    key_file = tmp_path / "vessel.key"
    key_file.write_bytes(KEY)
    vessel = ScriptedVessel()
    with UdpVessel(vessel, signing_key=KEY) as host:
        result = invoke(
            "--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file,
            "--signing-key", key_file,
        )  # fmt: skip

    assert result.exit_code == 0, result.stderr
    assert holds_the_file(vessel)


@pytest.mark.io
def test_a_vessel_that_signs_with_another_key_is_named_as_such(plan_file, tmp_path):
    key_file = tmp_path / "old.key"
    key_file.write_bytes(bytes(32))
    with UdpVessel(ScriptedVessel(), signing_key=KEY) as host:
        result = invoke(
            "--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file,
            "--signing-key", key_file, "--timeout", 1.5,
        )  # fmt: skip

    assert result.exit_code == 1
    assert result.stderr.count("\n") == 1
    assert "(system 1 signs with another key: " in result.stderr
    assert "frames failed our signature check)" in result.stderr


@pytest.mark.io
def test_no_heartbeat_from_a_wrong_sysid_names_the_system_heard(plan_file):
    vessel = ScriptedVessel(system_id=2)
    with UdpVessel(vessel) as host:
        result = invoke(
            "--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file, "--sysid", 9,
            "--timeout", 1,
        )  # fmt: skip

    assert result.exit_code == 1
    assert result.stderr == (
        "no heartbeat: none from system 9 component 1 within 1 s "
        "(heard system 2 there, not 9: is --sysid right?)\n"
    )
    assert result.stdout == ""


@pytest.mark.io
def test_no_heartbeat_on_a_silent_port_says_nothing_was_heard(plan_file):
    connection = f"udpin:127.0.0.1:{free_port()}"
    result = invoke("--to", connection, "--plan", plan_file, "--timeout", 0.3)

    assert result.exit_code == 1
    assert result.stderr == (
        "no heartbeat: none from system 1 component 1 within 0.3 s "
        f"(nothing at all was heard on {connection})\n"
    )


@pytest.mark.io
def test_no_heartbeat_over_zenoh_that_reached_nobody_says_so(plan_file):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = invoke(
        "--to", f"zenoh:auvloc/vessels/asv1@{endpoint}", "--plan", plan_file,
        "--timeout", 0.3,
    )  # fmt: skip

    assert result.exit_code == 1
    assert result.stderr == (
        "no heartbeat: none from system 1 component 1 within 0.3 s "
        "(the zenoh session reached no router or peer)\n"
    )


class Denies(ScriptedVessel):
    def on_count(self, gcs, count, mission_type, now):
        return [self._ack(gcs, mavlink.MAV_MISSION_DENIED, mission_type)]


@pytest.mark.io
def test_a_refusal_names_the_mission_result(plan_file):
    with UdpVessel(Denies()) as host:
        result = invoke("--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file)

    assert result.exit_code == 1
    assert result.stderr == (
        "MAV_MISSION_DENIED: vessel answered MAV_MISSION_DENIED after 0 of 11 items "
        "[step SEND_COUNT]\n"
    )


class StopsAskingAfterTwoItems(ScriptedVessel):
    def on_item(self, gcs, msg, now):
        out = super().on_item(gcs, msg, now)
        return out if msg.seq < 1 else []


@pytest.mark.io
def test_an_upload_that_fails_midway_warns_that_the_vessel_may_hold_part_of_it(plan_file):
    with UdpVessel(StopsAskingAfterTwoItems(request_timeout_s=60.0)) as host:
        result = invoke("--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file)

    assert result.exit_code == 1
    assert result.stderr == (
        "timeout: no request for 9 s after item 1 (2 of 11 items sent) [step SEND_ITEMS]; "
        "the vessel may now hold part of the new mission, the rest of its old one after it "
        "(ArduPilot writes each item as it arrives): upload again before you start it\n"
    )


@pytest.mark.io
def test_a_refused_start_names_the_command_result(plan_file):
    vessel = ScriptedVessel(
        command_results={mavlink.MAV_CMD_DO_SET_MODE: mavlink.MAV_RESULT_DENIED}
    )
    with UdpVessel(vessel) as host:
        result = invoke("--to", f"udpout:127.0.0.1:{host.port}", "--plan", plan_file, "--start")

    assert result.exit_code == 1
    assert result.stderr.startswith("system 1 accepted 10 items after the home placeholder; ")
    assert "start failed: MAV_RESULT_DENIED: vessel answered MAV_CMD_DO_SET_MODE" in result.stderr
    assert result.stderr.count("\n") == 1


HOME_LINE = "0\t1\t0\t16\t0.000000\t0.000000\t0.000000\t0.000000\t47.000000\t8.000000\t0.000000\t1"
BAD_FILES = {
    "garbage.txt": "not a mission\n",
    "nan.waypoints": (
        f"QGC WPL 110\n# lake survey\n{HOME_LINE}\n"
        "1\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\tnan\t8.000100\t0.000000\t1\n"
    ),
    "far.waypoints": (
        f"QGC WPL 110\n{HOME_LINE}\n"
        "1\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t1e300\t8.000100\t0.000000\t1\n"
    ),
    "home-only.waypoints": f"QGC WPL 110\n{HOME_LINE}\n",
    "rally.txt": "RALLY 47.000700\t8.001100\t30.000000\t40.000000\t0.000000\t0\n",
    "survey.plan": (
        '{"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem", '
        '"complexItemType": "survey"}], "plannedHomePosition": [47, 8, 0]}}'
    ),
}


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--to", "udpout:127.0.0.1:9"], "give exactly one of --plan FILE.plan and --wpl FILE"),
        (
            ["--to", "udpout:127.0.0.1:9", "--plan", "PLAN", "--wpl", "WPL"],
            "give exactly one of --plan FILE.plan and --wpl FILE",
        ),
        (["--to", "udpout:127.0.0.1:9", "--plan", "MISSING"], "missing.plan: no such file"),
        (["--to", "udpout:127.0.0.1:9", "--wpl", "garbage.txt"], "garbage.txt: is neither QGC"),
        (["--to", "udpout:127.0.0.1:9", "--wpl", "nan.waypoints"], "line 4: latitude: NaN"),
        (["--to", "udpout:127.0.0.1:9", "--wpl", "far.waypoints"], "line 3: latitude: 1e+300 is"),
        (["--to", "udpout:127.0.0.1:9", "--wpl", "home-only.waypoints"], "no mission items"),
        (["--to", "udpout:127.0.0.1:9", "--wpl", "rally.txt"], "MAVProxy rally point file"),
        (["--to", "udpout:127.0.0.1:9", "--plan", "survey.plan"], "complexItemType 'survey'"),
        (
            ["--to", "udpout:127.0.0.1:9", "--plan", "PLAN", "--signing-key", "SHORTKEY"],
            "--signing-key: ",
        ),
        (["--to", "zenoh:", "--plan", "PLAN"], "--to: 'zenoh:': no key prefix after 'zenoh:'"),
        (["--to", "udpout:127.0.0.1:9", "--plan", "PLAN", "--arm"], "--arm arms the vessel"),
    ],
    ids=[
        "neither",
        "both",
        "missing-file",
        "garbage",
        "nan-latitude",
        "latitude-1e300",
        "home-only",
        "rally-file",
        "complex-item",
        "bad-key",
        "bad-connection",
        "arm-without-start",
    ],
)
def test_bad_input_is_one_line_and_exit_2(arguments, message, plan_file, wpl_file, tmp_path):
    for name, text in BAD_FILES.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "short.key").write_bytes(b"0123")
    paths = {
        "PLAN": plan_file,
        "WPL": wpl_file,
        "MISSING": tmp_path / "missing.plan",
        "SHORTKEY": tmp_path / "short.key",
        **{name: tmp_path / name for name in BAD_FILES},
    }

    result = invoke(*[paths.get(argument, argument) for argument in arguments])

    assert result.exit_code == 2
    assert message in result.stderr
    assert result.stderr.count("\n") == 1
    assert result.stdout == ""


@pytest.mark.parametrize(
    ("connection", "code", "message"),
    [
        ("bogus:::", 2, "--to: 'bogus:::' is not a MAVLink connection"),
        (
            "udpout:127.0.0.1:99999",
            2,
            "--to: 'udpout:127.0.0.1:99999': port 99999 is not in 1..65535",
        ),
        ("tcp:127.0.0.1", 2, "--to: 'tcp:127.0.0.1': expected tcp:HOST:PORT"),
        ("/dev/no-such-tty,57600", 1, "cannot open /dev/no-such-tty,57600: "),
    ],
    ids=["bogus", "port-99999", "no-port", "serial-missing"],
)
def test_a_connection_that_cannot_be_opened_is_one_line(plan_file, connection, code, message):
    result = invoke("--to", connection, "--plan", plan_file, "--timeout", 0.5)

    assert result.exit_code == code, result.output
    assert result.stderr.startswith(message), result.stderr
    assert result.stderr.count("\n") == 1
    # the zenoh form belongs to "none of the forms", not to a form with a bad port or host
    assert ("zenoh:PREFIX" in result.stderr) is (connection == "bogus:::")


@pytest.mark.io
def test_a_tcp_port_nobody_listens_on_is_one_line_and_stdout_stays_empty(plan_file):
    connection = f"tcp:127.0.0.1:{free_port()}"
    result = invoke("--to", connection, "--plan", plan_file, "--timeout", 0.5)

    assert result.exit_code == 1
    assert result.stderr == f"cannot open {connection}: [Errno 111] Connection refused\n"
    assert result.stdout == ""  # pymavlink's "... sleeping" retries are not our output


def test_a_connection_it_does_not_know_is_answered_with_every_form_zenoh_too(plan_file):
    result = invoke("--to", "bogus:::", "--plan", plan_file)
    assert result.exit_code == 2
    assert result.stderr.rstrip("\n").endswith(
        "or a serial device (/dev/ttyUSB0[,BAUD]); or zenoh:PREFIX[@ENDPOINT]"
    )
