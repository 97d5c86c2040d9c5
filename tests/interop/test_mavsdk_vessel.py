"""A MAVLink client that is not ours, MAVSDK 4.x, against a simulated vessel of `mission-sim run`.

As a ground station it must see an ArduPilot surface boat, upload a mission and download the same
one back (with ArduPilot's home as item 0), start it (MAVSDK: DO_SET_MODE AUTO, MISSION_START) and
watch the boat's reported position go to the waypoint at the vessel's configured speed.
"""

import json
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.mavlink_direct import MavlinkDirect
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from protocol.geo import Datum, enu2geodetic, geodetic2enu
from protocol.missions import ardupilot_stored, deg_to_e7, item_from_message
from tests.support.net import LOOPBACK, free_port, wait_for

pytestmark = pytest.mark.interop

DATUM = Datum(47.0, 8.0)
SPEED_UP = 10.0
CRUISE_M_S = 2.0
START_EN = (-20.0, -30.0)
WAYPOINT_EN = (-20.0, 50.0)
MISSION_SIM = str(Path(sys.executable).parent / "mission-sim")


def scenario(path: Path, port: int) -> Path:
    path.write_text(
        f"""
[datum]
lat = {DATUM.lat}
lon = {DATUM.lon}

[[targets]]
id = "auv1"
east = 0.0
north = 0.0
depth = 50.0

[[vessels]]
id = "asv1"
sysid = 1
east = {START_EN[0]}
north = {START_EN[1]}
max_speed = {CRUISE_M_S}
mavlink = "udpin:{LOOPBACK}:{port}"

[[vessels]]
id = "asv2"
sysid = 2
east = 30.0
north = -30.0
"""
    )
    return path


@pytest.fixture
def vessel(tmp_path):
    """`mission-sim run` at x10 with asv1 on a free UDP port; stopped by SIGTERM afterwards."""
    port = free_port(socket.SOCK_DGRAM)
    process = subprocess.Popen(
        [
            MISSION_SIM,
            "run",
            str(scenario(tmp_path / "interop.toml", port)),
            "--speed",
            str(SPEED_UP),
            "--listen",
            f"tcp/{LOOPBACK}:{free_port()}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    yield port
    process.send_signal(signal.SIGTERM)
    try:
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, stderr


@pytest.fixture
def ground_station():
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    yield mavsdk
    mavsdk.destroy()


def raw_item(seq, command, east_north, frame=6, param2=0.0, param3=0.0):
    lat, lon = enu2geodetic(*east_north, DATUM)
    return MissionItem(
        seq=seq,
        frame=frame,
        command=command,
        current=int(seq == 0),
        autocontinue=1,
        param2=param2,
        param3=param3,
        x=deg_to_e7(float(lat)),
        y=deg_to_e7(float(lon)),
        z=0.0,
        mission_type=0,
    )


class Listener:
    """MAVLink messages of one type as MAVSDK decodes them (MavlinkDirect), thread-safe."""

    def __init__(self, direct: MavlinkDirect, name: str):
        self.messages = []
        self._lock = threading.Lock()
        self.handle = direct.subscribe_message(name, self._on_message)

    def _on_message(self, message, _user_data):
        with self._lock:
            self.messages.append(json.loads(message.fields_json))

    def snapshot(self):
        with self._lock:
            return list(self.messages)


def test_mavsdk_flies_a_mission_on_the_simulated_boat(vessel, ground_station):
    ground_station.add_any_connection(f"udpout://{LOOPBACK}:{vessel}")
    system = ground_station.first_autopilot(60.0)
    assert system is not None, "MAVSDK found no autopilot"
    assert system.autopilot_type() == Autopilot.ARDUPILOT
    direct = MavlinkDirect(system)
    heartbeats = Listener(direct, "HEARTBEAT")
    assert wait_for(lambda: heartbeats.snapshot())
    heartbeat = heartbeats.snapshot()[-1]
    assert heartbeat["type"] == 11  # MAV_TYPE_SURFACE_BOAT
    assert heartbeat["autopilot"] == 3  # MAV_AUTOPILOT_ARDUPILOTMEGA

    mission = MissionRaw(system)
    items = [
        raw_item(0, 16, (0.0, 0.0), frame=0),  # ArduPilot's item 0: home, overwritten
        raw_item(1, 16, WAYPOINT_EN, param2=2.0),  # MAV_CMD_NAV_WAYPOINT
        raw_item(2, 17, WAYPOINT_EN, param3=5.0),  # MAV_CMD_NAV_LOITER_UNLIM
    ]
    mission.upload_mission(items)
    downloaded = mission.download_mission()
    assert len(downloaded) == 3
    fields = ("frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y")
    for sent, got in zip(items[1:], downloaded[1:], strict=True):
        # as a Rover gives it back: frame 6 as 3, the waypoint's acceptance radius as 0
        kept = ardupilot_stored(item_from_message(sent))
        assert [getattr(got, f) for f in fields] == pytest.approx(
            [float(getattr(kept, f)) for f in fields]
        )
    assert (downloaded[1].frame, downloaded[1].param2) == (3, 0.0)
    home_lat, home_lon = enu2geodetic(*START_EN, DATUM)
    assert (downloaded[0].x, downloaded[0].y) == (
        deg_to_e7(float(home_lat)),
        deg_to_e7(float(home_lon)),
    )

    positions = Listener(direct, "GLOBAL_POSITION_INT")
    reached = Listener(direct, "MISSION_ITEM_REACHED")
    Action(system).arm()
    mission.start_mission()
    telemetry = Telemetry(system)
    assert wait_for(lambda: telemetry.flight_mode() == FlightMode.MISSION, timeout_s=30.0)
    assert wait_for(lambda: any(m["seq"] == 1 for m in reached.snapshot()), timeout_s=60.0)

    track = positions.snapshot()
    time_s = np.array([m["time_boot_ms"] for m in track]) / 1000.0
    east, north = geodetic2enu(
        np.array([m["lat"] for m in track]) / 1e7, np.array([m["lon"] for m in track]) / 1e7, DATUM
    )
    assert np.hypot(east[-1] - WAYPOINT_EN[0], north[-1] - WAYPOINT_EN[1]) < 3.0
    cruising = (north > START_EN[1] + 15.0) & (north < WAYPOINT_EN[1] - 15.0)
    assert cruising.sum() >= 10
    speed = np.polyfit(time_s[cruising], north[cruising], 1)[0]
    assert speed == pytest.approx(CRUISE_M_S, rel=0.03)
    assert np.abs(east - START_EN[0]).max() < 0.5
