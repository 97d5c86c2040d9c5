"""The simulated ArduPilot Rover boat's autopilot (sim.autopilot), in sim time, without sockets."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.geo import Datum, enu2geodetic
from protocol.missions import MissionItem, deg_to_e7, path_mission, slot_mission
from protocol.vocabulary import RoverMode
from sim import vessel
from sim.autopilot import AutopilotConfig, Fix, RoverAutopilot
from sim.mission_server import UPLOAD_TIMEOUT_S, Peer
from tests.unit.mavlink_helpers import command_long, item_message, sent_by, types

DATUM = Datum(47.0, 8.0)
DT = 0.25
GCS = Peer("gcs", 255, 190)
PLACEHOLDER = MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=0, y=0)


def lat_lon(east, north):
    lat, lon = enu2geodetic(east, north, DATUM)
    return float(lat), float(lon)


def fix_at(east=0.0, north=0.0, heading=0.0):
    return Fix(east, north, None, None, 0.0, 0.0, heading)


class Boat:
    """An autopilot on the kinematic hull, its fix the true position (no GPS noise)."""

    def __init__(self, east=0.0, north=0.0, current=(0.0, 0.0)):
        self.autopilot = RoverAutopilot(AutopilotConfig(sysid=1), DATUM, fix_at(east, north))
        self.states = vessel.VesselStates(
            np.array([east]), np.array([north]), np.zeros(1), np.zeros(1)
        )
        self.limits = vessel.VesselLimits(np.full(1, 2.0), np.full(1, 0.5), np.full(1, 30.0))
        self.current = current
        self.t = 0.0
        self.sent = []

    def send(self, msg):
        out = self.autopilot.handle(sent_by(msg), GCS.link, self.t, self.t)
        self.sent += out
        return out

    def run(self, seconds):
        for _ in range(round(seconds / DT)):
            g = self.autopilot.guidance
            heading, speed = vessel.steer(
                self.states.east,
                self.states.north,
                self.states.heading_deg,
                np.array([g.kind]),
                np.array([g.east]),
                np.array([g.north]),
                np.array([g.radius_m]),
                np.array([g.speed]),
                self.limits.max_accel,
                np.array([g.reverse]),
            )
            self.states = vessel.step(self.states, heading, speed, self.limits, self.current, DT)
            self.t += DT
            velocity = vessel.ground_velocity(self.states, self.current)[0]
            fix = Fix(
                float(self.states.east[0]),
                float(self.states.north[0]),
                None,
                None,
                float(velocity[0]),
                float(velocity[1]),
                float(self.states.heading_deg[0]),
            )
            self.sent += self.autopilot.update(fix, self.t, self.t)
        return self

    @property
    def position(self):
        return float(self.states.east[0]), float(self.states.north[0])

    def of_type(self, kind):
        return [out.message for out in self.sent if out.message.get_type() == kind]

    def upload(self, items):
        out = self.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
        for seq, item in enumerate(items):
            out = self.send(item_message(item, seq))
        assert types(out)[0] == "MISSION_ACK" and out[0].message.type == 0

    def command(self, command, *params):
        out = self.send(command_long(command, *params))
        assert types(out)[0] == "COMMAND_ACK" and out[0].message.command == command
        return out[0].message.result

    def arm(self):
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0

    def set_mode(self, mode):
        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(mode)
        )


def slot(east, north, **kwargs):
    return [PLACEHOLDER, *slot_mission(*lat_lon(east, north), **kwargs)]


WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
LOITER = mavlink.MAV_CMD_NAV_LOITER_UNLIM


def item_at(east, north, command=WAYPOINT, **params):
    lat, lon = lat_lon(east, north)
    return MissionItem(command=command, x=deg_to_e7(lat), y=deg_to_e7(lon), **params)


def do(command, **params):
    return MissionItem(command=command, x=0, y=0, frame=mavlink.MAV_FRAME_MISSION, **params)


def texts(boat):
    return [msg.text for msg in boat.of_type("STATUSTEXT")]


def reached(boat):
    return [msg.seq for msg in boat.of_type("MISSION_ITEM_REACHED")]


def running(items, **boat_options):
    """A boat armed in AUTO on ``items`` (after the home placeholder)."""
    boat = Boat(**boat_options)
    boat.upload([PLACEHOLDER, *items])
    boat.arm()
    assert boat.set_mode(RoverMode.AUTO) == mavlink.MAV_RESULT_ACCEPTED
    return boat


def distance(boat, east, north):
    return float(np.hypot(boat.position[0] - east, boat.position[1] - north))


def test_it_says_it_is_an_ardupilot_boat_in_its_custom_mode():
    boat = Boat().run(1.0)
    heartbeat = boat.of_type("HEARTBEAT")[-1]
    assert heartbeat.type == mavlink.MAV_TYPE_SURFACE_BOAT
    assert heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert heartbeat.custom_mode == RoverMode.MANUAL
    assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    boat.arm()
    assert boat.set_mode(RoverMode.HOLD) == mavlink.MAV_RESULT_ACCEPTED
    heartbeat = boat.run(1.0).of_type("HEARTBEAT")[-1]
    assert heartbeat.custom_mode == RoverMode.HOLD
    assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert heartbeat.system_status == mavlink.MAV_STATE_ACTIVE


def test_telemetry_comes_at_its_rates_in_sim_time_and_set_message_interval_changes_them():
    boat = Boat().run(1.0)
    boat.sent.clear()
    boat.run(10.0)
    counts = {
        kind: len(boat.of_type(kind))
        for kind in ("HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS", "MISSION_CURRENT")
    }
    assert counts == {
        "HEARTBEAT": 10,
        "GLOBAL_POSITION_INT": 20,
        "SYS_STATUS": 10,
        "MISSION_CURRENT": 10,
    }
    assert boat.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 33.0, 250000.0) == 0
    assert boat.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0.0, -1.0) == 0
    boat.sent.clear()
    boat.run(10.0)
    assert len(boat.of_type("GLOBAL_POSITION_INT")) == 40 and boat.of_type("HEARTBEAT") == []
    assert (
        boat.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 24.0, 1e6) == mavlink.MAV_RESULT_DENIED
    )


def test_position_telemetry_is_the_fix_in_wgs84_with_sim_time():
    boat = Boat(east=30.0, north=-40.0).run(2.0)
    position = boat.of_type("GLOBAL_POSITION_INT")[-1]
    lat, lon = lat_lon(30.0, -40.0)
    assert (position.lat, position.lon) == (deg_to_e7(lat), deg_to_e7(lon))
    assert position.time_boot_ms == 2000


@pytest.mark.parametrize(
    ("msg_id", "reply"),
    [
        (148, "AUTOPILOT_VERSION"),
        (242, "HOME_POSITION"),
        (33, "GLOBAL_POSITION_INT"),
        (0, "HEARTBEAT"),
    ],
    ids=["version", "home", "position", "heartbeat"],
)
def test_request_message_is_acked_then_answered(msg_id, reply):
    boat = Boat()
    out = boat.send(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id)))
    assert types(out) == ["COMMAND_ACK", reply]
    assert out[0].message.result == mavlink.MAV_RESULT_ACCEPTED
    assert out[0].message.target_system == 255 and out[0].link == "gcs"


def test_the_version_claims_mission_int_and_mavlink2():
    boat = Boat()
    version = boat.send(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0))[1].message
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2


def test_unknown_commands_are_unsupported_and_other_systems_messages_ignored():
    boat = Boat()
    assert boat.command(mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_UNSUPPORTED
    assert boat.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 999.0) == mavlink.MAV_RESULT_DENIED
    assert boat.send(command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(2, 1))) == []
    assert boat.send(command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, target=(1, 5))) == []
    assert not boat.autopilot.armed


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize(
    ("command", "params"),
    [
        (mavlink.MAV_CMD_DO_SET_MODE, (1.0, float(RoverMode.HOLD))),
        (mavlink.MAV_CMD_REQUEST_MESSAGE, (33.0,)),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (33.0, 500_000.0)),
        (mavlink.MAV_CMD_DO_CHANGE_SPEED, (1.0, 1.5)),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)),
    ],
    ids=["set-mode", "request-message", "message-interval", "change-speed", "arm"],
)
@pytest.mark.parametrize("which", [0, 1], ids=["param1", "param2"])
def test_a_command_with_a_nan_or_infinite_param_is_denied_and_changes_nothing(
    command, params, which, bad
):
    # A stray frame with one used to end the simulation of every vessel (int() of a NaN).
    boat = Boat()
    params = list(params) + [0.0] * (2 - len(params))
    params[which] = bad
    before = (boat.autopilot.mode, boat.autopilot.armed)
    assert boat.command(command, *params) == mavlink.MAV_RESULT_DENIED
    assert (boat.autopilot.mode, boat.autopilot.armed) == before
    boat.run(3.0)  # every stream still at its rate (a NaN interval had stopped one)
    assert len(boat.of_type("GLOBAL_POSITION_INT")) >= 2


def test_auto_needs_a_mission():
    boat = Boat()
    assert boat.set_mode(RoverMode.AUTO) == mavlink.MAV_RESULT_FAILED
    assert boat.of_type("STATUSTEXT")[-1].text == "No Mission. Can't set AUTO."
    assert boat.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_FAILED
    assert boat.autopilot.mode == RoverMode.MANUAL


def test_a_mission_drives_to_the_slot_reaches_the_waypoint_and_keeps_station():
    boat = Boat(current=(0.1, 0.0))
    boat.upload(slot(0.0, 60.0, loiter_radius_m=4.0))
    boat.arm()
    assert boat.set_mode(RoverMode.AUTO) == 0
    assert boat.command(mavlink.MAV_CMD_MISSION_START) == 0
    boat.run(60.0)
    reached = [msg.seq for msg in boat.of_type("MISSION_ITEM_REACHED")]
    assert reached == [1]  # NAV_LOITER_UNLIM never completes (ArduPilot)
    texts = [msg.text for msg in boat.of_type("STATUSTEXT")]
    assert "Reached waypoint #1" in texts and "Reached waypoint #2" in texts
    assert boat.autopilot.mission_seq == 2
    guidance = boat.autopilot.guidance
    # LOIT_RADIUS governs, not the item's param3; the point held is where the boat stopped.
    assert guidance.kind == vessel.GuidanceKind.LOITER and guidance.radius_m == 2.0
    held = (guidance.east, guidance.north)
    assert np.hypot(held[0], held[1] - 60.0) < 2.0 + 1.0
    distances = []
    for _ in range(40):
        boat.run(5.0)
        distances.append(np.hypot(boat.position[0] - held[0], boat.position[1] - held[1]))
    assert max(distances) < 2.0 + 0.5
    assert boat.of_type("MISSION_ITEM_REACHED")[-1].seq == 1
    assert boat.of_type("MISSION_CURRENT")[-1].mission_state == mavlink.MISSION_STATE_ACTIVE


def test_a_disarmed_boat_runs_its_mission_logic_but_does_not_drive():
    boat = Boat()
    boat.upload(slot(0.0, 60.0))
    boat.set_mode(RoverMode.AUTO)
    boat.run(20.0)
    assert boat.position == (0.0, 0.0)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.STOP


def test_a_waypoint_holds_for_param1_seconds_before_it_is_complete():
    boat = Boat()
    hold = MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        x=deg_to_e7(lat_lon(0, 20)[0]),
        y=deg_to_e7(lat_lon(0, 20)[1]),
        param1=30.0,
    )
    last = MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        x=deg_to_e7(lat_lon(0, 30)[0]),
        y=deg_to_e7(lat_lon(0, 30)[1]),
    )
    boat.upload([PLACEHOLDER, hold, last])
    boat.arm()
    boat.set_mode(RoverMode.AUTO)
    boat.run(20.0)
    reached_at = boat.t
    assert boat.of_type("MISSION_ITEM_REACHED") == []
    while not boat.of_type("MISSION_ITEM_REACHED"):
        boat.run(DT)
        assert boat.t < reached_at + 60.0
    assert boat.t >= reached_at + 30.0 - 20.0  # reached within the first 20 s, then held 30 s
    boat.run(30.0)
    assert [m.seq for m in boat.of_type("MISSION_ITEM_REACHED")] == [1, 2]
    assert boat.of_type("STATUSTEXT")[-1].text == "Mission Complete"
    assert boat.of_type("MISSION_CURRENT")[-1].mission_state == mavlink.MISSION_STATE_COMPLETE
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.STOP


def test_set_current_restarts_the_mission_and_a_bad_item_fails():
    boat = Boat()
    boat.upload(slot(0.0, 40.0))
    boat.arm()
    boat.set_mode(RoverMode.AUTO)
    boat.run(40.0)
    assert boat.autopilot.mission_seq == 2
    assert boat.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 5.0) == mavlink.MAV_RESULT_FAILED
    assert boat.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0) == 0
    assert boat.of_type("MISSION_CURRENT")[-1].seq == 1
    boat.run(15.0)
    assert [m.seq for m in boat.of_type("MISSION_ITEM_REACHED")] == [1, 1]


def test_a_new_mission_restarts_the_item_being_driven_to_but_not_a_station_being_kept():
    boat = Boat()
    boat.upload(slot(0.0, 100.0))
    boat.arm()
    boat.set_mode(RoverMode.AUTO)
    boat.run(10.0)
    boat.upload(slot(100.0, 0.0))
    assert boat.autopilot.guidance.east == pytest.approx(100.0, abs=0.01)
    boat.run(90.0)
    assert np.hypot(boat.position[0] - 100.0, boat.position[1]) < 3.0
    boat.upload(slot(-50.0, 0.0))
    boat.run(30.0)
    assert np.hypot(boat.position[0] - 100.0, boat.position[1]) < 3.0  # still where it was
    boat.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0, 1.0)
    boat.run(100.0)
    assert np.hypot(boat.position[0] + 50.0, boat.position[1]) < 3.0


def test_an_upload_while_driving_reruns_the_item_now_at_the_current_index_not_item_1():
    boat = Boat()
    boat.upload([PLACEHOLDER, item_at(0.0, 10.0), item_at(0.0, 100.0, LOITER)])
    boat.arm()
    boat.set_mode(RoverMode.AUTO)
    boat.run(20.0)
    assert boat.autopilot.mission_seq == 2
    boat.upload([PLACEHOLDER, item_at(80.0, 0.0), item_at(-60.0, 60.0, LOITER)])
    assert "Auto mission changed, restarted command" in texts(boat)
    assert boat.autopilot.mission_seq == 2
    boat.run(120.0)
    assert np.hypot(boat.position[0] + 60.0, boat.position[1] - 60.0) < 4.0
    assert [m.seq for m in boat.of_type("MISSION_ITEM_REACHED")] == [1]


def test_an_upload_cut_off_in_auto_has_the_boat_run_the_half_new_mission_it_left():
    boat = Boat()
    boat.upload(slot(0.0, 100.0))
    boat.arm()
    boat.set_mode(RoverMode.AUTO)
    boat.run(10.0)
    assert boat.autopilot.mission_seq == 1
    new = slot(100.0, 0.0)
    boat.send(mavlink.MAVLink_mission_count_message(1, 1, len(new), 0))
    boat.send(item_message(new[0], 0))
    boat.send(item_message(new[1], 1))  # then the link is cut: item 2 never comes
    assert "Auto mission changed, restarted command" in texts(boat)
    assert boat.autopilot.guidance.east == pytest.approx(100.0, abs=0.01)
    assert boat.autopilot.server.uploading()
    boat.run(UPLOAD_TIMEOUT_S + 1.0)
    assert not boat.autopilot.server.uploading()
    assert "Mission upload timeout" in texts(boat)
    held = [(item.command, item.x, item.y) for item in boat.autopilot.server.items()[1:]]
    old_loiter = slot(0.0, 100.0)[2]  # at (0, 100)
    assert held == [(WAYPOINT, new[1].x, new[1].y), (LOITER, old_loiter.x, old_loiter.y)]
    # The hybrid mission runs: the new waypoint, then back to keep station at the old slot.
    boat.run(200.0)
    assert reached(boat) == [1]
    assert np.hypot(boat.position[0], boat.position[1] - 100.0) < 4.0


def test_a_running_mission_cannot_be_cleared():
    boat = Boat()
    boat.upload(slot(0.0, 40.0))
    boat.set_mode(RoverMode.AUTO)
    out = boat.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert types(out) == ["MISSION_ACK"] and out[0].message.type == mavlink.MAV_MISSION_ERROR
    boat.set_mode(RoverMode.HOLD)
    out = boat.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert out[0].message.type == mavlink.MAV_MISSION_ACCEPTED


def test_guided_goes_to_the_position_target_and_keeps_station_there():
    boat = Boat()
    lat, lon = lat_lon(-30.0, 20.0)
    target = mavlink.MAVLink_set_position_target_global_int_message(
        0,
        1,
        1,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        0b110111111000,
        deg_to_e7(lat),
        deg_to_e7(lon),
        0.0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    boat.arm()
    boat.send(target)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.STOP  # ignored outside GUIDED
    assert boat.set_mode(RoverMode.GUIDED) == 0
    boat.send(target)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.GOTO_STOP
    boat.run(60.0)
    assert np.hypot(boat.position[0] + 30.0, boat.position[1] - 20.0) < 2.5
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.LOITER


def test_hold_drifts_and_loiter_keeps_station_where_it_was_entered():
    boat = Boat(current=(0.2, 0.0))
    boat.arm()
    boat.set_mode(RoverMode.HOLD)
    boat.run(50.0)
    assert boat.position[0] == pytest.approx(10.0)
    boat.set_mode(RoverMode.LOITER)
    boat.run(200.0)
    assert np.hypot(boat.position[0] - 10.0, boat.position[1]) < 2.0 + 1.0


def test_arming_moves_home_to_where_the_boat_is():
    boat = Boat(current=(0.5, 0.0))
    boat.run(20.0)
    boat.arm()
    home = boat.send(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, 242.0))[1].message
    lat, lon = lat_lon(10.0, 0.0)
    assert abs(home.latitude - deg_to_e7(lat)) <= 1 and abs(home.longitude - deg_to_e7(lon)) <= 1


def test_mission_set_current_answers_by_broadcast_and_set_mode_by_ack():
    boat = Boat()
    speed = do(mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=1.0)
    boat.upload([PLACEHOLDER, speed, item_at(0.0, 40.0), item_at(0.0, 40.0, LOITER)])
    boat.sent.clear()
    boat.send(mavlink.MAVLink_mission_set_current_message(1, 1, 1))
    # GCS_MAVLINK::handle_mission_set_current echoes the seq asked for (item 1, the speed
    # change), then the stream names the navigation command to run (item 2).
    currents = boat.of_type("MISSION_CURRENT")
    assert [current.seq for current in currents] == [1, 2]
    for current in currents:  # a stopped mission outside AUTO: not started, never paused
        assert (current.total, current.mission_state, current.mission_mode) == (
            3,
            mavlink.MISSION_STATE_NOT_STARTED,
            0,
        )
    boat.sent.clear()
    assert boat.send(mavlink.MAVLink_mission_set_current_message(1, 1, 9)) == []
    boat.arm()
    out = boat.send(
        mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 10)
    )
    assert types(out)[0] == "COMMAND_ACK" and out[0].message.result == mavlink.MAV_RESULT_ACCEPTED
    assert boat.autopilot.mode == RoverMode.AUTO and boat.autopilot.mission_seq == 2
    assert boat.autopilot.guidance.north == pytest.approx(40.0, abs=0.01)


def test_an_empty_upload_in_auto_stops_the_boat_until_auto_is_entered_again():
    boat = Boat()
    boat.upload(slot(0.0, 60.0))
    boat.arm()
    boat.set_mode(RoverMode.AUTO)
    boat.run(5.0)
    boat.upload([])
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.STOP
    boat.run(1.0)
    assert boat.of_type("MISSION_CURRENT")[-1].mission_state == mavlink.MISSION_STATE_NO_MISSION
    boat.upload(slot(0.0, 60.0))
    boat.run(1.0)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.STOP
    boat.set_mode(RoverMode.HOLD)
    boat.set_mode(RoverMode.AUTO)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.GOTO


def test_a_mission_upload_or_set_current_leaves_loiter_keeping_station():
    boat = Boat()
    boat.arm()
    boat.set_mode(RoverMode.LOITER)
    boat.upload(slot(0.0, 40.0))
    boat.send(mavlink.MAVLink_mission_set_current_message(1, 1, 1))
    guidance = boat.autopilot.guidance
    assert guidance.kind == vessel.GuidanceKind.LOITER and (guidance.east, guidance.north) == (0, 0)
    assert boat.autopilot.mission_seq == 1


def test_mission_start_with_first_or_last_item_is_denied_and_does_nothing_in_auto():
    boat = Boat()
    boat.upload(slot(0.0, 30.0))
    boat.arm()
    assert boat.command(mavlink.MAV_CMD_MISSION_START, 1.0, 2.0) == mavlink.MAV_RESULT_DENIED
    assert boat.autopilot.mode == RoverMode.MANUAL
    assert boat.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED
    assert boat.autopilot.mode == RoverMode.AUTO
    boat.run(40.0)
    assert boat.autopilot.mission_seq == 2
    boat.upload(slot(60.0, 30.0))
    assert boat.command(mavlink.MAV_CMD_MISSION_START) == mavlink.MAV_RESULT_ACCEPTED
    assert boat.command(mavlink.MAV_CMD_MISSION_START, 1.0, 0.0) == mavlink.MAV_RESULT_DENIED
    boat.run(40.0)
    assert distance(boat, 0.0, 30.0) < 4.0  # keeps station: nothing restarted the mission
    assert boat.autopilot.mission_seq == 2


def test_disarming_outside_auto_resets_the_mission_to_its_start_but_not_in_auto():
    boat = running([item_at(0.0, 20.0), item_at(0.0, 20.0, LOITER)])
    boat.run(30.0)
    assert boat.autopilot.mission_seq == 2
    boat.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)  # in AUTO: kept
    boat.arm()
    assert boat.autopilot.mission_seq == 2
    boat.set_mode(RoverMode.HOLD)
    boat.set_mode(RoverMode.AUTO)
    assert boat.autopilot.mission_seq == 2  # AUTO resumes where the mission was
    boat.set_mode(RoverMode.HOLD)
    boat.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    boat.arm()
    boat.set_mode(RoverMode.AUTO)
    assert boat.autopilot.mission_seq == 1


def test_loiter_holds_the_point_where_the_boat_stops_not_where_it_was_asked():
    boat = Boat()
    boat.arm()
    boat.set_mode(RoverMode.GUIDED)
    lat, lon = lat_lon(0.0, 500.0)
    boat.send(
        mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 6, 0b110111111000, deg_to_e7(lat), deg_to_e7(lon), 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )
    boat.run(30.0)
    entered_at = boat.position
    assert boat.states.speed[0] == pytest.approx(2.0)
    boat.set_mode(RoverMode.LOITER)
    guidance = boat.autopilot.guidance
    # 2 m/s braking at 0.5 m/s^2 stops 4 m on.
    assert guidance.north - entered_at[1] == pytest.approx(4.0, abs=0.6)
    boat.run(60.0)
    assert distance(boat, guidance.east, guidance.north) < 2.0 + 0.3


def test_do_set_mission_current_with_param2_resumes_a_completed_mission_without_it_stays():
    boat = running([item_at(0.0, 20.0)])
    boat.run(30.0)
    assert reached(boat) == [1] and "Mission Complete" in texts(boat)
    assert boat.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0, 0.0) == 0
    boat.upload([PLACEHOLDER, item_at(0.0, 60.0)])
    boat.run(30.0)
    assert distance(boat, 0.0, 20.0) < 3.0 and reached(boat) == [1]
    assert boat.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0, 1.0) == 0
    assert boat.of_type("MISSION_CURRENT")[-1].seq == 1
    boat.run(40.0)
    assert distance(boat, 0.0, 60.0) < 3.0 and reached(boat) == [1, 1]


def test_do_jump_repeats_its_loop_the_given_number_of_times_and_set_current_resets_it():
    loop = [
        item_at(0.0, 15.0),
        item_at(15.0, 15.0),
        do(mavlink.MAV_CMD_DO_JUMP, param1=1.0, param2=2.0),
        item_at(15.0, 0.0),
    ]
    boat = running(loop)
    boat.run(200.0)
    assert reached(boat) == [1, 2, 1, 2, 1, 2, 4]
    assert "Mission Complete" in texts(boat)
    boat.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0, 1.0)
    boat.run(200.0)
    assert reached(boat) == [1, 2, 1, 2, 1, 2, 4] * 2


def test_do_change_speed_changes_the_measured_speed_until_the_mode_changes():
    def cruise(items):
        boat = running(items)
        boat.run(50.0)  # on the long leg north, well past the speed change
        return float(np.hypot(*vessel.ground_velocity(boat.states, boat.current)[0])), boat

    legs = [item_at(0.0, 20.0), item_at(0.0, 400.0)]
    default, _ = cruise(legs)
    slowed, boat = cruise(
        [legs[0], do(mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=0.8), legs[1]]
    )
    assert default == pytest.approx(2.0, abs=0.05)
    assert slowed == pytest.approx(0.8, abs=0.05)
    assert "speed: 0.8 m/s" in texts(boat)
    boat.set_mode(RoverMode.HOLD)
    boat.set_mode(RoverMode.AUTO)
    boat.run(20.0)
    assert boat.states.speed[0] == pytest.approx(2.0, abs=0.05)  # WP_SPEED again


def test_return_to_launch_drives_home_and_the_mission_ends_there():
    boat = running([item_at(60.0, 0.0), do(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)])
    while reached(boat) != [1]:
        boat.run(DT)
        assert boat.t < 60.0
    assert distance(boat, 60.0, 0.0) < 2.0 + 0.5
    boat.run(80.0)
    assert distance(boat, 0.0, 0.0) < 2.0 + 1.0
    assert reached(boat) == [1, 2] and texts(boat)[-1] == "Mission Complete"


def test_do_set_home_moves_home_and_rtl_goes_there():
    boat = running(
        [
            item_at(0.0, 30.0),
            item_at(-40.0, 10.0, mavlink.MAV_CMD_DO_SET_HOME, param1=0.0),
            item_at(40.0, 30.0),
            do(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH),
        ]
    )
    boat.run(150.0)
    assert distance(boat, -40.0, 10.0) < 3.0


def test_loiter_time_and_nav_delay_keep_station_for_their_time():
    boat = running(
        [
            item_at(0.0, 20.0, mavlink.MAV_CMD_NAV_LOITER_TIME, param1=30.0),
            do(mavlink.MAV_CMD_NAV_DELAY, param1=20.0),
            item_at(0.0, 40.0),
        ]
    )
    boat.run(20.0)
    assert "Reached waypoint #1. Loiter for 30 seconds" in texts(boat) and reached(boat) == []
    arrived = boat.t
    while reached(boat) != [1]:
        boat.run(DT)
    assert boat.t - arrived == pytest.approx(30.0, abs=20.0)
    assert "Finished active loiter" in texts(boat)
    left_loiter = boat.t
    while reached(boat) != [1, 2]:
        boat.run(DT)
    assert boat.t - left_loiter == pytest.approx(20.0, abs=0.5)
    assert distance(boat, 0.0, 20.0) < 3.0
    boat.run(30.0)
    assert reached(boat) == [1, 2, 3]


def test_loiter_turns_circles_the_point_the_given_number_of_times():
    boat = running([item_at(0.0, 30.0, mavlink.MAV_CMD_NAV_LOITER_TURNS, param1=2.0, param3=15.0)])
    radii = []
    while not reached(boat):
        boat.run(1.0)
        radii.append(distance(boat, 0.0, 30.0))
        assert boat.t < 300.0
    circling = radii[30:]
    assert min(circling) > 15.0 - 3.0 and max(circling) < 15.0 + 3.0
    # Two turns of 94 m at 2 m/s, after 15 m to the circle.
    assert boat.t == pytest.approx(2 * 2 * np.pi * 15.0 / 2.0 + 15.0 / 2.0, rel=0.25)


def test_condition_distance_holds_back_the_do_commands_after_it():
    boat = running(
        [
            item_at(0.0, 10.0),
            do(mavlink.MAV_CMD_CONDITION_DISTANCE, param1=50.0),
            do(mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=1.0),
            item_at(0.0, 210.0),
        ]
    )
    boat.run(60.0)  # on the leg to the second waypoint, about 90 m to go: not yet
    assert boat.states.speed[0] == pytest.approx(2.0, abs=0.05)
    while "speed: 1.0 m/s" not in texts(boat):
        boat.run(DT)
        assert boat.t < 120.0
    assert distance(boat, 0.0, 210.0) == pytest.approx(50.0, abs=1.0)


def test_do_set_reverse_drives_astern():
    boat = running([do(mavlink.MAV_CMD_DO_SET_REVERSE, param1=1.0), item_at(0.0, -60.0)])
    boat.run(60.0)
    assert distance(boat, 0.0, -60.0) < 3.0
    assert boat.states.heading_deg[0] == pytest.approx(0.0, abs=10.0)  # bow north, went south


def test_commands_rover_cannot_run_are_skipped_and_servo_commands_accepted_without_effect():
    boat = running(
        [
            item_at(0.0, 10.0, mavlink.MAV_CMD_NAV_TAKEOFF),
            do(mavlink.MAV_CMD_DO_SET_SERVO, param1=9.0, param2=1900.0),
            item_at(0.0, 20.0),
            do(mavlink.MAV_CMD_DO_MOUNT_CONTROL, param1=10.0),
            item_at(0.0, 30.0, LOITER),
        ]
    )
    boat.run(60.0)
    assert boat.autopilot.mission_seq == 5 and distance(boat, 0.0, 30.0) < 3.0
    assert "Skipping invalid cmd #205" in texts(boat)
    assert reached(boat) == [3, 4]  # the waypoint, and the mount command skipped


def test_a_path_mission_drives_each_leg_at_its_speed_and_keeps_the_paths_time():
    # A path of 10 s steps: 1.0 m/s north, then 1.6 m/s east, then 0.6 m/s north.
    times = np.arange(0.0, 130.0, 10.0)
    velocity = np.array([(0.0, 1.0)] * 4 + [(1.6, 0.0)] * 4 + [(0.0, 0.6)] * 4)
    path = np.vstack([[0.0, 0.0], np.cumsum(velocity * 10.0, axis=0)])
    items = path_mission([lat_lon(*point) for point in path[1:]], list(np.hypot(*velocity.T)))
    boat = running(items)
    behind = []
    for k in range(1, len(times)):
        boat.run(10.0)
        behind.append(distance(boat, *path[k]))
    # A few metres behind the path's clock (the speed changes at each corner), never falling
    # further behind along a leg.
    assert max(behind) < 6.0
    assert all(abs(behind[k] - behind[k - 1]) < 0.1 for k in (2, 6, 10))
    boat.run(30.0)
    assert distance(boat, *path[-1]) < 2.0 + 0.5  # holds its last point


def horizon_path(speeds, step_s=10.0):
    """A horizon path from (0, 0) north, one leg of ``step_s`` seconds per speed (m/s): its
    points after the start (ENU m), as path_mission takes them."""
    return np.column_stack([np.zeros(len(speeds)), np.cumsum(np.asarray(speeds) * step_s)])


def ground_speed(boat):
    return float(np.hypot(*vessel.ground_velocity(boat.states, boat.current)[0]))


# A horizon plan's leg speeds (10 s steps) below the boat's WP_SPEED of 2 m/s.
LEG_SPEEDS = [1.2, 1.5, 1.0]


def test_entering_auto_keeps_station_so_a_speed_change_before_the_first_waypoint_is_lost():
    # ModeAuto::_enter for a boat: the Loiter submode; the DO_CHANGE_SPEED run before the first
    # waypoint goes to ModeLoiter (Rover says "speed: 1.2 m/s" all the same), and the first leg
    # is driven at WP_SPEED
    first = horizon_path(LEG_SPEEDS)[0]
    boat = running([do(mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=1.2), item_at(*first)])
    assert "speed: 1.2 m/s" in texts(boat)
    boat.run(5.0)
    assert ground_speed(boat) == pytest.approx(2.0, abs=0.05)


def test_a_path_missions_first_leg_is_driven_at_its_speed_on_entering_auto():
    points = horizon_path(LEG_SPEEDS)
    boat = running(path_mission([lat_lon(*point) for point in points], LEG_SPEEDS))
    boat.run(5.0)  # half way along the first leg (12 m)
    assert ground_speed(boat) == pytest.approx(1.2, abs=0.05)
    assert boat.autopilot.mission_seq == 3  # the waypoint "here" (item 1) is behind it
    boat.run(10.0)
    assert ground_speed(boat) == pytest.approx(1.5, abs=0.05)  # the second leg's


def test_a_new_path_started_while_keeping_station_at_the_last_ones_end_drives_its_own_speeds():
    # In AUTO at the end of a path (its NAV_LOITER_UNLIM): Loiter submode. The speed set last
    # (1.0 m/s, the last leg's) stays the waypoint controller's; a new path's first leg must not
    # be driven at it, nor at WP_SPEED.
    points = horizon_path(LEG_SPEEDS)
    boat = running(path_mission([lat_lon(*point) for point in points], LEG_SPEEDS))
    boat.run(60.0)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.LOITER
    end = points[-1]
    speeds = [1.4, 1.1]
    new = [(end[0] + 14.0, end[1]), (end[0] + 25.0, end[1])]
    boat.upload([PLACEHOLDER, *path_mission([lat_lon(*point) for point in new], speeds)])
    assert boat.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0, 1.0) == 0
    boat.run(5.0)
    assert ground_speed(boat) == pytest.approx(1.4, abs=0.05)


def test_mission_current_says_what_ardupilot_says():
    # GCS_MAVLINK::send_mission_current: total without home (0 with home alone), never PAUSED
    # (a stopped mission is NOT_STARTED), mission_mode 1 in AUTO and 0 elsewhere
    def current(boat):
        message = boat.run(1.0).of_type("MISSION_CURRENT")[-1]
        return message.seq, message.total, message.mission_state, message.mission_mode

    boat = Boat()
    assert current(boat) == (0, 0, mavlink.MISSION_STATE_NO_MISSION, 0)
    boat = running(slot_mission(*lat_lon(0.0, 40.0)))
    assert current(boat) == (1, 2, mavlink.MISSION_STATE_ACTIVE, 1)
    boat.set_mode(RoverMode.HOLD)
    assert current(boat) == (1, 2, mavlink.MISSION_STATE_NOT_STARTED, 0)
