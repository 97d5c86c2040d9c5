"""The daemon's vessel port (service/mavlink_port.py) and horizon mode's GUIDED execution
(service/guided.py) on the simulator's Rover boat, over the MAVLink client, in fake time held to
10 sim seconds per second: what the port reads of the boat's reports, and the speeds the boat
drives at, measured on its hull."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import MissionClient
from mission_planner.service.guided import GuidedWorker
from mission_planner.service.mavlink_port import MavlinkVesselPort
from mission_planner.service.planlog import PlanLog
from protocol.geo import enu2geodetic
from protocol.messages import PathPoint, VesselPath
from protocol.missions import slot_mission
from protocol.vocabulary import RoverMode
from tests.support.boat import DATUM, SimulatedBoat
from tests.support.fake_link import FakeLink
from tests.unit.mavlink_helpers import command_long, sent_by

PACE = 10.0  # sim seconds per wall second
STEP_S = 10.0  # a horizon plan's step
LEG_SPEED = 1.2  # m/s, below the boat's WP_SPEED of 2 m/s


class PacedLink(FakeLink):
    """A FakeLink for the port's two threads (its pump, the worker's commands), its fake clock
    held to ``pace`` sim seconds per wall second (PACE unless changed)."""

    def __init__(self, peer: SimulatedBoat) -> None:
        super().__init__(peer)
        self.lock = threading.RLock()
        self.pace = PACE

    def send(self, msg: mavlink.MAVLink_message) -> None:
        with self.lock:
            super().send(msg)

    def recv(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        with self.lock:
            before = self.clock.t
            msg = super().recv(timeout_s)
            advanced = self.clock.t - before
        time.sleep(advanced / self.pace)
        return msg


def path_north(speeds: list[float]) -> VesselPath:
    """A path from (0, 0) north, one STEP_S leg per speed (m/s)."""
    north = np.concatenate(([0.0], np.cumsum(np.asarray(speeds) * STEP_S)))
    points = []
    for k, n in enumerate(north):
        lat, lon = enu2geodetic(0.0, float(n), DATUM)
        points.append(PathPoint(t=k * STEP_S, east=0.0, north=n, lat=float(lat), lon=float(lon)))
    return VesselPath(vessel="asv1", points=points)


def test_the_port_counts_the_slot_items_from_ardupilots_mission_current():
    # ArduPilot's MISSION_CURRENT total leaves home out: 0 with home alone, 2 for a slot mission
    boat = SimulatedBoat()
    link = PacedLink(boat)
    port = MavlinkVesselPort("asv1", MissionClient(link, 1, clock=link.clock), arm=False)
    try:
        speeds_until(boat, link, 2.0)
        assert port.snapshot().mission_count == 0
        lat, lon = enu2geodetic(0.0, 30.0, DATUM)
        port.upload_mission(slot_mission(float(lat), float(lon)), timeout_s=10.0)
        speeds_until(boat, link, link.clock.t + 2.0)
        assert port.snapshot().mission_count == 2
    finally:
        port.close()


@pytest.fixture
def driven(tmp_path):
    """The boat, its link, and a GuidedWorker driving it along a path at LEG_SPEED."""
    boat = SimulatedBoat()
    link = PacedLink(boat)
    port = MavlinkVesselPort("asv1", MissionClient(link, 1, clock=link.clock))
    log = PlanLog(tmp_path / "plans.sqlite")
    worker = GuidedWorker(
        port,
        log,
        DATUM,
        clock=link.clock.now,
        max_speed=2.0,
        command_timeout_s=5.0,
        retries=2,
        backoff_initial_s=0.1,
        backoff_max_s=0.5,
    )
    worker.start()
    worker.assign("plan-1", path_north([LEG_SPEED] * 12), 0.0)
    yield boat, link
    worker.stop(5.0)
    port.close()
    log.close()


def speeds_until(boat: SimulatedBoat, link: PacedLink, until_s: float) -> list[float]:
    """The boat's speed (m/s) sampled until sim time ``until_s``."""
    speeds = []
    while link.clock.t < until_s:
        time.sleep(0.02)
        speeds.append(boat.speed)
    return speeds


def operator(boat: SimulatedBoat, link: PacedLink, command: int, *params: float) -> None:
    """A command to the boat from another ground station (its operator's)."""
    with link.lock:
        boat.on_message(sent_by(command_long(command, *params)), link.clock.t)


def test_the_path_is_driven_at_its_speed(driven):
    boat, link = driven
    speeds_until(boat, link, 15.0)
    on_the_way = speeds_until(boat, link, 30.0)
    assert np.mean(on_the_way) == pytest.approx(LEG_SPEED, abs=0.1)  # not WP_SPEED
    assert boat.position[1] == pytest.approx(LEG_SPEED * link.clock.t, abs=3.0)


def test_after_its_operator_switched_it_out_of_guided_and_back_it_drives_the_paths_speed(driven):
    # Entering GUIDED resets Rover's speed to WP_SPEED (wp_nav.init()): the worker sets the
    # path's speed again, though it is the one it set before. Half a second in LOITER, too short
    # for the boat to fall behind enough that catching up changes the speed anyway; in real time,
    # with HEARTBEAT at 10 Hz, so that the worker sees it whatever the machine's load.
    boat, link = driven
    speeds_until(boat, link, 30.0)
    operator(
        boat, link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1e5
    )
    link.pace = 1.0
    for mode in (RoverMode.LOITER, RoverMode.GUIDED):
        operator(
            boat,
            link,
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            float(mode),
        )
        speeds_until(boat, link, link.clock.t + 0.5)
    link.pace = PACE
    after = speeds_until(boat, link, link.clock.t + 10.0)
    # Catching up, a little above the path's 1.2 m/s; at WP_SPEED it would be 2 m/s.
    assert max(after) < LEG_SPEED + 0.4
    assert np.mean(after[-20:]) == pytest.approx(LEG_SPEED, abs=0.15)
