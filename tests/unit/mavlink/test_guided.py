"""Driving a Rover boat in GUIDED with the client: mode, position targets and their report,
DO_CHANGE_SPEED, streaming (mission_planner/mavlink/guided.py), against the simulator's boat in
fake time."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import CommandResult
from mission_planner.mavlink.guided import POSITION_SETPOINT_MASK, GuidedStep
from protocol.geo import enu2geodetic
from protocol.missions import deg_to_e7
from protocol.vocabulary import RoverMode
from tests.support.boat import DATUM, SimulatedBoat
from tests.support.fake_link import client_for
from tests.support.vessel import ScriptedVessel


def point_e7(east: float, north: float) -> tuple[int, int]:
    lat, lon = enu2geodetic(east, north, DATUM)
    return deg_to_e7(float(lat)), deg_to_e7(float(lon))


def guided(boat: SimulatedBoat):
    client, link = client_for(boat)
    assert client.arm().ok
    assert client.set_mode(RoverMode.GUIDED).ok
    return client, link


def test_a_position_target_is_confirmed_by_the_boats_report_and_driven_to():
    boat = SimulatedBoat()
    client, link = guided(boat)

    outcome = client.set_position_target(*point_e7(0.0, 60.0))

    assert outcome.ok, outcome
    assert outcome.detail == "vessel reports the target as its own"
    sent = link.sent_of("SET_POSITION_TARGET_GLOBAL_INT")[0]
    assert sent.type_mask == POSITION_SETPOINT_MASK  # z used: Rover drops a position with z ignored
    assert sent.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (client.state.target_lat_e7, client.state.target_lon_e7) == point_e7(0.0, 60.0)
    client.poll(45.0)
    east, north = boat.position
    assert abs(east) < 1.0 and abs(north - 60.0) < 2.5
    assert client.state.last_reached_seq == 0


def test_do_change_speed_is_accepted_keeping_station_without_effect_and_taken_with_a_target():
    boat = SimulatedBoat()
    client, _ = guided(boat)

    assert client.change_speed(1.2).ok  # keeping station: ACCEPTED, for ModeLoiter
    assert client.set_position_target(*point_e7(0.0, 400.0)).ok
    client.poll(20.0)
    assert abs(boat.speed - 2.0) < 0.05  # WP_SPEED: the speed before the target was lost

    outcome = client.change_speed(1.2)
    assert outcome.ok, outcome
    client.poll(20.0)
    assert abs(boat.speed - 1.2) < 0.05


def test_a_target_outside_guided_times_out_naming_what_the_boat_reports():
    boat = SimulatedBoat()
    client, link = client_for(boat)
    assert client.arm().ok
    assert client.set_mode(RoverMode.LOITER).ok  # reports its loiter point, takes no target

    outcome = client.set_position_target(*point_e7(0.0, 60.0))

    assert outcome.result is CommandResult.TIMEOUT and outcome.step is GuidedStep.AWAIT_REPORT
    assert "did not take the target after 6 tries: it reports (47.0000000, 8.0000000)" in str(
        outcome
    )
    assert len(link.sent_of("SET_POSITION_TARGET_GLOBAL_INT")) == 6


def test_a_vessel_that_reports_no_target_times_out_saying_so():
    client, _ = client_for(ScriptedVessel())

    outcome = client.set_position_target(*point_e7(0.0, 60.0))

    assert outcome.result is CommandResult.TIMEOUT
    assert "no POSITION_TARGET_GLOBAL_INT came (is it streamed?)" in outcome.detail


def test_a_target_reached_at_once_is_confirmed_by_mission_item_reached():
    boat = SimulatedBoat()
    client, _ = guided(boat)

    outcome = client.set_position_target(*point_e7(0.5, 0.5))  # within WP_RADIUS

    assert outcome.ok and outcome.detail == "vessel reached the target"


def test_streamed_targets_need_no_answer_and_the_state_shows_what_the_boat_took():
    boat = SimulatedBoat()
    client, link = guided(boat)
    assert client.set_position_target(*point_e7(0.0, 10.0)).ok
    assert client.change_speed(1.5).ok  # the pace of the point, as a path's leg speed
    for second in range(30):
        client.send_position_target(*point_e7(0.0, 10.0 + 1.5 * second))
        client.poll(1.0)
    assert len(link.sent_of("SET_POSITION_TARGET_GLOBAL_INT")) == 31
    reported = (client.state.target_lat_e7, client.state.target_lon_e7)
    assert reported in (point_e7(0.0, 10.0 + 42.0), point_e7(0.0, 10.0 + 43.5))  # 1 Hz report
    assert 35.0 < boat.position[1] < 52.0  # it follows the moving point, behind it


def test_set_message_interval_asks_for_the_target_report():
    boat = SimulatedBoat()
    client, link = guided(boat)
    assert client.set_message_interval(87, 0.25).ok
    sent = link.sent_of("COMMAND_LONG")[-1]
    assert (sent.command, sent.param1, sent.param2) == (
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        87.0,
        250_000.0,
    )
    end = link.clock.now() + 2.0
    reports = 0
    while link.clock.now() < end:
        msg = link.recv(end - link.clock.now())
        reports += msg is not None and msg.get_type() == "POSITION_TARGET_GLOBAL_INT"
    assert reports == 8  # four a second instead of one
