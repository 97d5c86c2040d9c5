"""COMMAND_LONG (set mode, start) against a scripted vessel, in fake time."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import CommandResult
from mission_planner.mavlink.command import IN_PROGRESS_TIMEOUT_S, CommandStep
from protocol.geo import enu2geodetic
from protocol.missions import MissionItem, deg_to_e7, path_mission, slot_mission
from protocol.vocabulary import RoverMode
from tests.support.boat import DATUM, SimulatedBoat
from tests.support.fake_link import client_for
from tests.support.vessel import ScriptedVessel

MAV_RESULTS = [
    (code, entry.name)
    for code, entry in mavlink.enums["MAV_RESULT"].items()
    if code not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS)
    and entry.name != "MAV_RESULT_ENUM_END"
]


@pytest.mark.parametrize("mode", list(RoverMode), ids=[mode.name for mode in RoverMode])
def test_set_mode_sends_the_rover_custom_mode_and_the_state_follows(mode):
    vessel = ScriptedVessel()
    client, link = client_for(vessel)

    outcome = client.set_mode(mode)
    client.poll(1.0)

    assert outcome.ok, outcome
    command = link.sent_of("COMMAND_LONG")[0]
    assert (command.command, command.param1, command.param2) == (
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        int(mode),
    )
    assert client.state.rover_mode is mode


@pytest.mark.parametrize("armed", [True, False], ids=["arm", "disarm"])
def test_arm_sends_component_arm_disarm_and_the_state_follows(armed):
    vessel = ScriptedVessel()
    vessel.armed = not armed
    client, link = client_for(vessel)

    outcome = client.arm(armed)
    client.poll(1.0)

    assert outcome.ok, outcome
    command = link.sent_of("COMMAND_LONG")[0]
    assert (command.command, command.param1) == (
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        1.0 if armed else 0.0,
    )
    assert client.state.armed is armed


@pytest.mark.parametrize(("code", "name"), MAV_RESULTS, ids=[name for _, name in MAV_RESULTS])
def test_a_refused_command_names_the_mav_result_and_the_command(code, name):
    vessel = ScriptedVessel(command_results={mavlink.MAV_CMD_DO_SET_MODE: code})
    client, _ = client_for(vessel)

    outcome = client.set_mode(RoverMode.AUTO)

    assert outcome.result.value == name
    assert (
        str(outcome)
        == f"{name}: vessel answered MAV_CMD_DO_SET_MODE with {name} [step SEND_COMMAND]"
    )


def test_an_unknown_mav_result_is_named_by_its_number():
    vessel = ScriptedVessel(command_results={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: 6})
    client, _ = client_for(vessel)

    outcome = client.arm()

    assert outcome.result is CommandResult.UNKNOWN_RESULT
    assert "MAV_RESULT 6" in outcome.detail


class NoAck(ScriptedVessel):
    def on_command(self, gcs, msg):
        return []


def test_an_unacknowledged_command_is_resent_with_rising_confirmation_then_times_out():
    client, link = client_for(NoAck())

    outcome = client.set_mode(RoverMode.HOLD)

    assert outcome.result is CommandResult.TIMEOUT
    assert [c.confirmation for c in link.sent_of("COMMAND_LONG")] == [0, 1, 2, 3, 4, 5]
    assert outcome.detail == "no COMMAND_ACK for MAV_CMD_DO_SET_MODE after 6 tries"


class InProgress(ScriptedVessel):
    """Answers IN_PROGRESS at once, and the final result ``final_after_s`` later (or never)."""

    def __init__(self, final_after_s: float | None) -> None:
        super().__init__()
        self.final_after_s = final_after_s
        self.final_at: float | None = None
        self.pending: tuple | None = None

    def on_command(self, gcs, msg):
        self.pending = (gcs, msg.command)
        return [
            mavlink.MAVLink_command_ack_message(
                msg.command, mavlink.MAV_RESULT_IN_PROGRESS, 10, 0, *gcs
            )
        ]

    def on_message(self, msg, now):
        if msg.get_type() == "COMMAND_LONG" and self.final_after_s is not None:
            self.final_at = now + self.final_after_s
        return super().on_message(msg, now)

    def next_wakeup(self):
        wake = super().next_wakeup()
        return min(wake, self.final_at) if self.final_at is not None else wake

    def on_time(self, now):
        out = super().on_time(now)
        if self.final_at is not None and now >= self.final_at:
            self.final_at = None
            gcs, command = self.pending
            out.append(
                mavlink.MAVLink_command_ack_message(
                    command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, *gcs
                )
            )
        return out


def test_in_progress_waits_for_the_final_ack_without_resending():
    client, link = client_for(InProgress(final_after_s=4.0))

    outcome = client.set_mode(RoverMode.AUTO)

    assert outcome.ok, outcome
    assert outcome.step is CommandStep.IN_PROGRESS
    assert len(link.sent_of("COMMAND_LONG")) == 1


def test_in_progress_without_a_final_ack_times_out():
    client, link = client_for(InProgress(final_after_s=None))
    started = link.clock.now()

    outcome = client.set_mode(RoverMode.AUTO)

    assert outcome.result is CommandResult.TIMEOUT
    assert "in progress" in outcome.detail
    assert link.clock.now() - started == pytest.approx(IN_PROGRESS_TIMEOUT_S, abs=0.2)


class AcksOtherCommands(ScriptedVessel):
    def on_command(self, gcs, msg):
        return [
            mavlink.MAVLink_command_ack_message(
                mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_RESULT_DENIED, 0, 0, *gcs
            ),
            *super().on_command(gcs, msg),
        ]


def test_an_ack_for_another_command_is_not_the_answer():
    client, _ = client_for(AcksOtherCommands())

    assert client.set_mode(RoverMode.LOITER).ok


def test_start_sets_the_first_slot_item_current_then_switches_ardupilot_to_auto():
    vessel = ScriptedVessel()
    vessel.current_seq = 2  # keeping station on the old mission's loiter
    client, link = client_for(vessel)

    outcome = client.start()

    assert outcome.ok, outcome
    commands = link.sent_of("COMMAND_LONG")
    assert [c.command for c in commands] == [
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
        mavlink.MAV_CMD_DO_SET_MODE,
    ]
    assert (commands[0].param1, commands[0].param2) == (1.0, 1.0)
    assert vessel.custom_mode == RoverMode.AUTO and vessel.current_seq == 1
    assert outcome.detail == "vessel runs the mission from item 1, in AUTO"


def test_start_falls_back_on_mission_set_current_where_the_command_is_unsupported():
    vessel = ScriptedVessel(
        command_results={mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: mavlink.MAV_RESULT_UNSUPPORTED}
    )
    vessel.missions[0] = [*slot_mission(47.0, 8.0)] * 2  # it sets only items it holds
    client, link = client_for(vessel)

    outcome = client.start()

    assert outcome.ok, outcome
    assert [m.seq for m in link.sent_of("MISSION_SET_CURRENT")] == [1]
    assert [c.command for c in link.sent_of("COMMAND_LONG")] == [
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
        mavlink.MAV_CMD_DO_SET_MODE,
    ]
    assert vessel.current_seq == 1 and vessel.custom_mode == RoverMode.AUTO


class AcceptsWithoutEcho(ScriptedVessel):
    def on_command(self, gcs, msg):
        return super().on_command(gcs, msg)[:1]


def test_start_is_not_done_until_mission_current_names_the_item():
    client, link = client_for(AcceptsWithoutEcho())
    started = link.clock.now()

    outcome = client.start()

    assert outcome.result is CommandResult.TIMEOUT
    assert outcome.detail == (
        "vessel accepted MAV_CMD_DO_SET_MISSION_CURRENT but no MISSION_CURRENT named item 1"
    )
    assert outcome.step is CommandStep.AWAIT_EFFECT
    assert len(link.sent_of("COMMAND_LONG")) == 1  # accepted: not sent again
    assert link.clock.now() - started == pytest.approx(1.5 * 6, abs=0.3)


def test_start_on_other_autopilots_only_starts_the_mission():
    client, link = client_for(ScriptedVessel(autopilot=mavlink.MAV_AUTOPILOT_PX4))

    assert client.start().ok
    assert [c.command for c in link.sent_of("COMMAND_LONG")] == [mavlink.MAV_CMD_MISSION_START]


def test_start_stops_when_auto_is_refused():
    vessel = ScriptedVessel(
        command_results={mavlink.MAV_CMD_DO_SET_MODE: mavlink.MAV_RESULT_DENIED}
    )
    client, link = client_for(vessel)

    outcome = client.start()

    assert outcome.result is CommandResult.DENIED
    assert [c.command for c in link.sent_of("COMMAND_LONG")] == [
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
        mavlink.MAV_CMD_DO_SET_MODE,
    ]


def test_commands_need_a_heartbeat_first():
    client, link = client_for(ScriptedVessel(heartbeat_period_s=None), heartbeat_timeout_s=1.0)

    outcome = client.start()

    assert outcome.result is CommandResult.NO_HEARTBEAT
    assert link.sent == []


def path_items(points_en: list[tuple[float, float]]) -> list:
    """A path mission (a waypoint "here", then a DO_CHANGE_SPEED before each leg's waypoint)
    through ENU points, each leg at 1.5 m/s."""
    points = [tuple(float(v) for v in enu2geodetic(e, n, DATUM)) for e, n in points_en]
    return path_mission(points, [1.5] * len(points))


def item_at(east: float, north: float) -> MissionItem:
    lat, lon = (float(v) for v in enu2geodetic(east, north, DATUM))
    return MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=deg_to_e7(lat), y=deg_to_e7(lon))


def test_start_of_a_mission_that_begins_with_a_do_command_is_confirmed_at_its_first_waypoint():
    # ArduPilot's MISSION_CURRENT names the navigation command it runs: item 2, after item 1's
    # DO_CHANGE_SPEED (many a ground station's missions)
    boat = SimulatedBoat()
    client, _ = client_for(boat)
    speed = MissionItem(
        command=mavlink.MAV_CMD_DO_CHANGE_SPEED,
        x=0,
        y=0,
        frame=mavlink.MAV_FRAME_MISSION,
        param1=1.0,
        param2=1.5,
    )
    assert client.upload([speed, item_at(0.0, 40.0), item_at(30.0, 60.0)]).ok
    assert client.arm().ok

    outcome = client.start()

    assert outcome.ok, outcome
    assert outcome.detail == "vessel runs the mission from item 1, heading for item 2, in AUTO"
    client.poll(20.0)
    assert client.state.rover_mode is RoverMode.AUTO and client.state.mission_current_seq == 2
    # a boat's AUTO starts keeping station: the speed change before the first waypoint went to
    # that, and the first leg is driven at WP_SPEED (2 m/s), not 1.5 m/s
    assert abs(boat.speed - 2.0) < 0.05


def test_start_of_a_path_mission_is_confirmed_and_its_first_leg_driven_at_its_speed():
    boat = SimulatedBoat()
    client, _ = client_for(boat)
    assert client.upload(path_items([(0.0, 40.0), (30.0, 60.0)])).ok
    assert client.arm().ok

    outcome = client.start()

    assert outcome.ok, outcome
    # item 1, the waypoint "here", reached at once: its MISSION_CURRENT names 1, then 3
    assert outcome.detail == "vessel runs the mission from item 1, in AUTO"
    client.poll(20.0)
    assert client.state.rover_mode is RoverMode.AUTO and client.state.mission_current_seq == 3
    assert abs(boat.speed - 1.5) < 0.05 and 25.0 < boat.position[1] < 32.0


def test_mission_set_current_on_a_do_command_is_confirmed_by_its_echo():
    client, _ = client_for(SimulatedBoat())
    assert client.upload(path_items([(0.0, 40.0), (30.0, 60.0)])).ok

    outcome = client.set_current(4)  # the second leg's DO_CHANGE_SPEED

    # ArduPilot echoes the seq asked for, though its stream then names item 5
    assert outcome.ok, outcome
    assert outcome.detail == "current item is 4"


def test_a_mission_that_starts_with_a_waypoint_is_confirmed_at_it_as_before():
    client, _ = client_for(SimulatedBoat())
    assert client.upload(slot_mission(*(float(v) for v in enu2geodetic(0.0, 30.0, DATUM)))).ok

    outcome = client.start()

    assert outcome.ok, outcome
    assert outcome.detail == "vessel runs the mission from item 1, in AUTO"
