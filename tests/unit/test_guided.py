"""The simulated boat in GUIDED, as ArduPilot Rover takes a ground station's setpoints
(sim.autopilot; docs/design.md, "Known pitfalls": Rover GUIDED), in sim time, without sockets."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import deg_to_e7
from protocol.vocabulary import RoverMode
from sim import vessel
from tests.unit.mavlink_helpers import command_long, types
from tests.unit.test_autopilot import Boat, distance, lat_lon, reached, texts

RELATIVE_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
IGNORE = {
    "position": 0b111,
    "velocity": 0b111 << 3,
    "acceleration": 0b111 << 6,
    "yaw": 1 << 10,
    "yaw_rate": 1 << 11,
}
POSITION_ONLY = IGNORE["velocity"] | IGNORE["acceleration"] | IGNORE["yaw"] | IGNORE["yaw_rate"]
VELOCITY_ONLY = IGNORE["position"] | IGNORE["acceleration"] | IGNORE["yaw"] | IGNORE["yaw_rate"]


def setpoint(east=0.0, north=0.0, *, mask=POSITION_ONLY, frame=RELATIVE_INT, **fields):
    """SET_POSITION_TARGET_GLOBAL_INT at (east, north), other fields (vx, vy, yaw...) 0."""
    lat, lon = lat_lon(east, north)
    values = {"vx": 0.0, "vy": 0.0, "yaw": 0.0, "yaw_rate": 0.0, **fields}
    return mavlink.MAVLink_set_position_target_global_int_message(
        0,
        1,
        1,
        frame,
        mask,
        deg_to_e7(lat),
        deg_to_e7(lon),
        0.0,
        values["vx"],
        values["vy"],
        0.0,
        0.0,
        0.0,
        0.0,
        values["yaw"],
        values["yaw_rate"],
    )


def guided_boat(**options):
    boat = Boat(**options)
    boat.arm()
    assert boat.set_mode(RoverMode.GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    return boat


def ground_speed(boat):
    return float(np.hypot(*vessel.ground_velocity(boat.states, boat.current)[0]))


def course_deg(boat):
    east, north = vessel.ground_velocity(boat.states, boat.current)[0]
    return math.degrees(math.atan2(east, north))  # (-180, 180]


def change_speed(boat, speed, speed_type=1.0):
    return boat.command(mavlink.MAV_CMD_DO_CHANGE_SPEED, speed_type, speed, -1.0)


def test_guided_is_custom_mode_15_entered_by_do_set_mode_or_set_mode():
    boat = guided_boat().run(1.0)
    heartbeat = boat.of_type("HEARTBEAT")[-1]
    assert heartbeat.custom_mode == 15 and boat.autopilot.mode == RoverMode.GUIDED
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.LOITER  # it keeps station
    boat.set_mode(RoverMode.HOLD)
    out = boat.send(mavlink.MAVLink_set_mode_message(1, 1, 15))
    assert types(out) == ["COMMAND_ACK"] and out[0].message.result == 0
    assert boat.autopilot.mode == RoverMode.GUIDED


@pytest.mark.parametrize(
    "frame",
    [
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ],
    ids=["GLOBAL", "GLOBAL_INT", "GLOBAL_RELATIVE_ALT", "GLOBAL_RELATIVE_ALT_INT"],
)
def test_a_position_target_in_a_global_frame_is_driven_to(frame):
    boat = guided_boat()
    assert boat.send(setpoint(-30.0, 20.0, frame=frame)) == []  # no reply to a setpoint
    boat.run(60.0)
    assert distance(boat, -30.0, 20.0) < 2.5


@pytest.mark.parametrize(
    "frame", [mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_MISSION], ids=["LOCAL_NED", "MISSION"]
)
def test_a_position_target_in_another_frame_is_ignored(frame):
    boat = guided_boat()
    boat.send(setpoint(-30.0, 20.0, frame=frame))
    boat.run(30.0)
    assert distance(boat, 0.0, 0.0) < 0.5


def test_targets_are_ignored_outside_guided():
    boat = Boat()
    boat.arm()
    boat.set_mode(RoverMode.LOITER)
    boat.send(setpoint(0.0, 40.0))
    boat.run(30.0)
    assert distance(boat, 0.0, 0.0) < 0.5


def test_with_a_position_the_velocity_and_yaw_are_ignored():
    boat = guided_boat()
    # The velocity (2 m/s west) and the yaw (south) point away from the position (north).
    boat.send(setpoint(0.0, 60.0, mask=IGNORE["acceleration"], vx=0.0, vy=-2.0, yaw=math.pi))
    boat.run(5.0)
    assert course_deg(boat) == pytest.approx(0.0, abs=1.0)
    boat.run(45.0)
    assert distance(boat, 0.0, 60.0) < 2.5


@pytest.mark.parametrize(
    "mask",
    [POSITION_ONLY & ~IGNORE["acceleration"], 0, VELOCITY_ONLY & ~IGNORE["acceleration"]],
    ids=["position", "everything", "velocity"],
)
def test_a_setpoint_whose_acceleration_is_not_ignored_is_dropped_without_reply(mask):
    boat = guided_boat()
    boat.send(setpoint(0.0, 40.0))
    boat.run(5.0)
    boat.sent.clear()
    out = boat.send(setpoint(40.0, 0.0, mask=mask, vx=-2.0))
    assert [o.message.get_type() for o in out] == ["STATUSTEXT"]  # Rover's note, no ACK
    # Rover's "Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_IGNORE in mask", in one frame.
    assert texts(boat) == ["Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_I"]
    boat.run(40.0)
    assert distance(boat, 0.0, 40.0) < 2.5  # still the first target


def test_one_acceleration_bit_is_enough_and_any_position_bit_drops_the_position():
    boat = guided_boat()
    # Rover tests each group of bits with "any bit set": AX alone marks acceleration ignored,
    # and Z alone (a boat has no altitude to give) marks the whole position ignored.
    boat.send(setpoint(0.0, 40.0, mask=POSITION_ONLY & ~IGNORE["acceleration"] | 1 << 6))
    boat.run(40.0)
    assert distance(boat, 0.0, 40.0) < 2.5
    boat.send(setpoint(40.0, 40.0, mask=POSITION_ONLY | 1 << 2))
    boat.run(40.0)
    assert distance(boat, 0.0, 40.0) < 2.5


def test_a_position_target_never_times_out_and_is_reached_once_then_held():
    boat = guided_boat()
    boat.send(setpoint(0.0, 300.0))
    boat.run(120.0)  # no new setpoint for two minutes: still on its way
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.GOTO_STOP
    assert ground_speed(boat) == pytest.approx(2.0, abs=0.05)
    assert reached(boat) == []
    boat.run(60.0)
    assert reached(boat) == [0]  # one MISSION_ITEM_REACHED, seq 0
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.LOITER
    boat.run(120.0)
    assert distance(boat, 0.0, 300.0) < 2.0 + 0.5 and reached(boat) == [0]
    boat.send(setpoint(0.0, 320.0))
    boat.run(30.0)
    assert reached(boat) == [0, 0]  # one for each target


def test_a_target_moved_ahead_each_second_is_chased_without_stopping():
    boat = guided_boat()
    north = []
    for second in range(60):
        boat.send(setpoint(0.0, 4.0 + 1.8 * second))
        boat.run(1.0)
        north.append(boat.position[1])
    assert reached(boat) == []
    assert (north[-1] - north[-21]) / 20.0 == pytest.approx(1.8, abs=0.02)  # the target's pace


def test_velocity_setpoints_drive_on_their_heading_and_stop_3_s_after_the_last():
    boat = guided_boat()
    for _ in range(20):  # east at 1.5 m/s, streamed at 1 Hz
        boat.send(setpoint(mask=VELOCITY_ONLY, vx=0.0, vy=1.5))
        boat.run(1.0)
    assert course_deg(boat) == pytest.approx(90.0, abs=1.0)
    assert ground_speed(boat) == pytest.approx(1.5, abs=0.05)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.GOTO
    boat.run(1.5)  # 2.5 s after the last setpoint: still going
    assert "target not received last 3secs, stopping" not in texts(boat)
    boat.run(1.0)
    assert "target not received last 3secs, stopping" in texts(boat)
    assert boat.autopilot.guidance.kind == vessel.GuidanceKind.LOITER
    stopped_at = boat.position
    boat.run(60.0)
    assert distance(boat, *stopped_at) < 2.0 + 4.0 + 0.5  # held near where it stopped


def test_a_velocity_setpoint_is_capped_at_wp_speed_and_a_yaw_gives_its_heading():
    boat = guided_boat()
    for _ in range(30):
        boat.send(setpoint(mask=VELOCITY_ONLY & ~IGNORE["yaw"], vx=5.0, vy=0.0, yaw=math.pi / 2))
        boat.run(1.0)
    assert course_deg(boat) == pytest.approx(90.0, abs=1.0)  # the yaw's, not the velocity's
    assert ground_speed(boat) == pytest.approx(2.0, abs=0.05)  # WP_SPEED, not 5 m/s


def test_a_turn_rate_setpoint_turns_the_boat_at_that_rate():
    boat = guided_boat()
    mask = IGNORE["position"] | IGNORE["acceleration"] | IGNORE["yaw"]
    headings = []
    for _ in range(10):
        boat.send(setpoint(mask=mask, vx=1.0, vy=0.0, yaw_rate=math.radians(10.0)))
        boat.run(1.0)
        headings.append(float(boat.states.heading_deg[0]))
    turned = np.diff(np.unwrap(np.radians(headings)))
    assert np.degrees(turned[3:]) == pytest.approx(10.0, abs=0.5)


def test_do_change_speed_while_keeping_station_is_accepted_but_the_target_is_driven_at_wp_speed():
    # Rover's ModeGuided keeps station in its Loiter submode and hands the speed to ModeLoiter,
    # which never uses it: ACCEPTED, and the next target is driven at WP_SPEED (2 m/s here)
    boat = guided_boat()
    assert change_speed(boat, 1.2) == mavlink.MAV_RESULT_ACCEPTED
    assert change_speed(boat, -1.0) == mavlink.MAV_RESULT_FAILED
    boat.send(setpoint(0.0, 200.0))
    boat.run(20.0)
    assert ground_speed(boat) == pytest.approx(2.0, abs=0.05)
    assert change_speed(boat, 0.01) == mavlink.MAV_RESULT_FAILED  # AR_WPNav's least speed


@pytest.mark.parametrize("mode", [RoverMode.HOLD, RoverMode.MANUAL, RoverMode.LOITER])
def test_do_change_speed_outside_auto_and_guided_is_accepted_and_guided_starts_at_wp_speed(mode):
    boat = guided_boat()
    assert boat.set_mode(mode) == mavlink.MAV_RESULT_ACCEPTED
    assert change_speed(boat, 1.2) == mavlink.MAV_RESULT_ACCEPTED  # Mode::set_desired_speed
    assert boat.set_mode(RoverMode.GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    boat.send(setpoint(0.0, 200.0))
    boat.run(20.0)
    assert ground_speed(boat) == pytest.approx(2.0, abs=0.05)


def test_do_change_speed_is_taken_with_a_target():
    boat = guided_boat()
    boat.send(setpoint(0.0, 400.0))
    assert change_speed(boat, 1.0, speed_type=2.0) == mavlink.MAV_RESULT_DENIED  # climb speed
    assert change_speed(boat, 1.0) == mavlink.MAV_RESULT_ACCEPTED
    boat.run(30.0)
    assert ground_speed(boat) == pytest.approx(1.0, abs=0.05)
    boat.send(setpoint(0.0, 500.0))  # a new target keeps the speed
    boat.run(10.0)
    assert ground_speed(boat) == pytest.approx(1.0, abs=0.05)
    assert change_speed(boat, 5.0) == mavlink.MAV_RESULT_ACCEPTED
    boat.run(20.0)
    assert ground_speed(boat) == pytest.approx(2.0, abs=0.05)  # the hull's top speed


def test_every_mode_change_resets_the_speed_to_wp_speed():
    boat = guided_boat()
    boat.send(setpoint(0.0, 400.0))
    assert change_speed(boat, 0.8) == mavlink.MAV_RESULT_ACCEPTED
    boat.run(20.0)
    assert ground_speed(boat) == pytest.approx(0.8, abs=0.05)
    boat.set_mode(RoverMode.HOLD)
    boat.set_mode(RoverMode.GUIDED)
    boat.send(setpoint(0.0, 400.0))
    boat.run(20.0)
    assert ground_speed(boat) == pytest.approx(2.0, abs=0.05)


def test_do_change_speed_is_refused_on_a_velocity_setpoint():
    boat = guided_boat()
    boat.send(setpoint(mask=VELOCITY_ONLY, vx=1.0, vy=0.0))
    assert change_speed(boat, 1.5) == mavlink.MAV_RESULT_FAILED


def test_the_position_target_is_reported_back_as_given_then_the_point_held():
    boat = guided_boat()
    lat, lon = lat_lon(0.0, 30.0)
    boat.sent.clear()
    boat.send(setpoint(0.0, 30.0))
    boat.run(3.0)
    reports = boat.of_type("POSITION_TARGET_GLOBAL_INT")
    assert np.all(np.diff([r.time_boot_ms for r in reports[1:]]) == 1000)  # once a second
    last = reports[-1]
    assert (last.lat_int, last.lon_int) == (deg_to_e7(lat), deg_to_e7(lon))
    assert last.coordinate_frame == mavlink.MAV_FRAME_GLOBAL
    assert last.type_mask == POSITION_ONLY | 0xF000  # only the position is meant
    boat.run(40.0)
    held = boat.of_type("POSITION_TARGET_GLOBAL_INT")[-1]
    assert (
        0 < abs(held.lat_int - last.lat_int) < 270
    )  # the stopping point, within 3 m (1.1 cm a unit)
    boat.sent.clear()
    boat.send(setpoint(mask=VELOCITY_ONLY, vx=1.0))
    boat.run(2.0)
    assert boat.of_type("POSITION_TARGET_GLOBAL_INT") == []  # no position on a heading
    boat.set_mode(RoverMode.HOLD)
    boat.sent.clear()
    boat.run(2.0)
    assert boat.of_type("POSITION_TARGET_GLOBAL_INT") == []


def test_guided_keeps_the_hulls_speed_and_turn_limits():
    boat = guided_boat()
    boat.run(1.0)
    boat.send(setpoint(0.0, -100.0))  # behind the boat, which faces north
    headings = []
    for _ in range(8):
        boat.run(1.0)
        headings.append(float(boat.states.heading_deg[0]))
    turned = np.degrees(np.abs(np.diff(np.unwrap(np.radians(headings)))))
    assert turned.max() <= 30.0 + 1e-9 and turned.max() > 25.0  # max_turn_rate 30 deg/s
    boat.run(30.0)
    assert ground_speed(boat) <= 2.0 + 1e-9


def test_a_set_message_interval_stops_the_position_target_stream():
    boat = guided_boat()
    boat.send(setpoint(0.0, 100.0))
    result = boat.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 87.0, -1.0)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    boat.sent.clear()
    boat.run(3.0)
    assert boat.of_type("POSITION_TARGET_GLOBAL_INT") == []
    out = boat.send(command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, 87.0))
    assert types(out) == ["COMMAND_ACK", "POSITION_TARGET_GLOBAL_INT"]
