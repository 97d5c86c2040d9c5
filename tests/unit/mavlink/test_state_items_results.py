"""Vessel state, item conversion, the ArduPilot placeholder and the result enums: pure functions."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import CommandResult, MissionResult, Outcome
from mission_planner.mavlink.items import (
    first_difference,
    with_home_placeholder,
    without_home_placeholder,
)
from mission_planner.mavlink.state import (
    HEARTBEAT_LOST_AFTER_S,
    HEARTBEAT_STALE_AFTER_S,
    VesselTelemetry,
    apply_message,
)
from mission_planner.mavlink.transfer import UploadStep, UploadTransfer
from protocol.missions import item_from_message, item_message
from protocol.vocabulary import LinkState, RoverMode
from tests.support.missions import fence, mission

ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def over_the_wire(msg: mavlink.MAVLink_message, system: int = 1, component: int = 1):
    """``msg`` packed by (system, component) and parsed back, as a receiver gets it."""
    (decoded,) = mavlink.MAVLink(None).parse_buffer(
        msg.pack(mavlink.MAVLink(None, system, component))
    )
    return decoded


def heartbeat(autopilot: int = ARDUPILOT, custom_mode: int = 10, base_mode: int = 1):
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SURFACE_BOAT,
        autopilot,
        base_mode,
        custom_mode,
        mavlink.MAV_STATE_ACTIVE,
        3,
    )


def test_heartbeat_position_and_mission_progress_fold_into_the_state():
    state = VesselTelemetry(1, 1)
    for t, msg in enumerate(
        [
            heartbeat(
                base_mode=mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            ),
            mavlink.MAVLink_global_position_int_message(
                5, 470000001, 80000002, 3000, 1500, 120, -250, 0, 9000
            ),
            mavlink.MAVLink_mission_current_message(2, 5),
            mavlink.MAVLink_mission_item_reached_message(1),
        ]
    ):
        state = apply_message(state, over_the_wire(msg), float(t))

    assert (state.heartbeat_at_s, state.position_at_s) == (0.0, 1.0)
    assert (state.autopilot, state.vehicle_type) == (ARDUPILOT, mavlink.MAV_TYPE_SURFACE_BOAT)
    assert state.is_ardupilot
    assert state.armed
    assert state.rover_mode is RoverMode.AUTO
    assert (state.lat_e7, state.lon_e7, state.relative_alt_m) == (470000001, 80000002, 1.5)
    assert (state.velocity_north_m_s, state.velocity_east_m_s, state.heading_deg) == (
        1.2,
        -2.5,
        90.0,
    )
    assert (state.mission_current_seq, state.mission_total, state.last_reached_seq) == (2, 5, 1)


@pytest.mark.parametrize(
    ("source", "why"),
    [((2, 1), "other system"), ((1, 191), "companion computer")],
    ids=["other-system", "other-component"],
)
def test_messages_of_other_systems_and_components_leave_the_state_alone(source, why):
    state = VesselTelemetry(1, 1)

    assert apply_message(state, over_the_wire(heartbeat(), *source), 0.0) == state, why


def test_a_time_since_boot_that_goes_back_is_a_reboot_and_a_late_datagram_is_not():
    state = VesselTelemetry(1, 1)
    for time_boot_ms, boots in ((600_000, 0), (601_000, 0), (600_700, 0), (3_000, 1), (4_000, 1)):
        msg = mavlink.MAVLink_global_position_int_message(time_boot_ms, 1, 2, 0, 0, 0, 0, 0, 0)
        state = apply_message(state, over_the_wire(msg), 0.0)
        assert (state.time_boot_ms, state.boots) == (time_boot_ms, boots)


def test_unknown_heading_is_none():
    msg = mavlink.MAVLink_global_position_int_message(0, 1, 2, 0, 0, 0, 0, 0, 0xFFFF)

    assert apply_message(VesselTelemetry(1, 1), over_the_wire(msg), 0.0).heading_deg is None


@pytest.mark.parametrize(
    ("age_s", "status"),
    [
        (0.0, LinkState.ONLINE),
        (HEARTBEAT_STALE_AFTER_S - 0.01, LinkState.ONLINE),
        (HEARTBEAT_STALE_AFTER_S, LinkState.STALE),
        (HEARTBEAT_LOST_AFTER_S - 0.01, LinkState.STALE),
        (HEARTBEAT_LOST_AFTER_S, LinkState.LOST),
    ],
    ids=["fresh", "just-online", "stale", "just-stale", "lost"],
)
def test_link_status_by_heartbeat_age(age_s, status):
    state = apply_message(VesselTelemetry(1, 1), over_the_wire(heartbeat()), 100.0)

    assert state.link_status(100.0 + age_s) is status


def test_never_heard_is_unknown():
    assert VesselTelemetry(1, 1).link_status(0.0) is LinkState.UNKNOWN


@pytest.mark.parametrize(
    ("autopilot", "custom_mode", "mode"),
    [(ARDUPILOT, 4, RoverMode.HOLD), (ARDUPILOT, 11, None), (mavlink.MAV_AUTOPILOT_PX4, 10, None)],
    ids=["hold", "unknown-mode", "not-ardupilot"],
)
def test_rover_mode_only_for_ardupilot_modes_the_planner_knows(autopilot, custom_mode, mode):
    state = apply_message(
        VesselTelemetry(1, 1), over_the_wire(heartbeat(autopilot, custom_mode)), 0.0
    )

    assert state.rover_mode is mode


@pytest.mark.parametrize(
    "item",
    [*mission(1), *fence(1), replace(mission(1)[0], autocontinue=False, z=-12.5, param4=45.0)],
    ids=["waypoint", "loiter", "fence-vertex", "odd-fields"],
)
def test_items_survive_mission_item_int_on_the_wire(item):
    msg = over_the_wire(item_message(item, 7, 2, 3))

    assert (msg.seq, msg.target_system, msg.target_component, msg.current) == (7, 2, 3, 0)
    assert item_from_message(msg).same_as(item)
    assert item_from_message(msg).x == item.x
    assert item_from_message(msg).y == item.y


def test_the_upload_marks_item_zero_current_and_no_other():
    transfer = UploadTransfer(mission(2), target_system=1, target_component=1)
    transfer.start(0.0)
    sent = []
    for seq in range(2):
        request = mavlink.MAVLink_mission_request_int_message(255, 190, seq, 0)
        sent += [
            m
            for m in transfer.handle(over_the_wire(request), 0.1 * (seq + 1))
            if m.get_type() == "MISSION_ITEM_INT"
        ]
    assert [(m.seq, m.current) for m in sent] == [(0, 1), (1, 0)]


def test_ardupilot_gets_a_placeholder_at_its_position():
    items = mission(2)

    wire = with_home_placeholder(items, autopilot=ARDUPILOT, home_e7=(471234567, 81234567))

    assert wire[1:] == items
    assert (wire[0].command, wire[0].x, wire[0].y) == (
        mavlink.MAV_CMD_NAV_WAYPOINT,
        471234567,
        81234567,
    )
    assert wire[0].frame == mavlink.MAV_FRAME_GLOBAL


def test_without_a_position_the_placeholder_sits_on_the_first_item():
    items = mission(2)

    wire = with_home_placeholder(items, autopilot=ARDUPILOT)

    assert (wire[0].x, wire[0].y) == (items[0].x, items[0].y)


@pytest.mark.parametrize(
    ("items", "autopilot", "mission_type"),
    [
        (mission(2), mavlink.MAV_AUTOPILOT_PX4, 0),
        (mission(2), None, 0),
        (fence(), ARDUPILOT, mavlink.MAV_MISSION_TYPE_FENCE),
        (fence(mission_type=2), ARDUPILOT, mavlink.MAV_MISSION_TYPE_RALLY),
        ([], ARDUPILOT, 0),
    ],
    ids=["px4", "unknown-autopilot", "fence", "rally", "empty"],
)
def test_no_placeholder_otherwise(items, autopilot, mission_type):
    assert with_home_placeholder(items, autopilot=autopilot, mission_type=mission_type) == items


@pytest.mark.parametrize(
    ("autopilot", "mission_type", "dropped"),
    [(ARDUPILOT, 0, 1), (mavlink.MAV_AUTOPILOT_PX4, 0, 0), (ARDUPILOT, 1, 0)],
    ids=["ardupilot", "px4", "ardupilot-fence"],
)
def test_without_home_placeholder_undoes_with_home_placeholder(autopilot, mission_type, dropped):
    items = mission(2) if mission_type == 0 else fence()
    wire = with_home_placeholder(items, autopilot=autopilot, mission_type=mission_type)

    assert len(wire) == len(items) + dropped
    assert without_home_placeholder(wire, autopilot=autopilot, mission_type=mission_type) == items


def test_first_difference_names_what_differs():
    items = mission(2)
    changed = [*items[:2], replace(items[2], y=items[2].y + 1), items[3]]

    assert first_difference(items, list(items), ardupilot=False) is None
    assert (
        first_difference(items, items[:3], ardupilot=False) == "vessel holds 3 items, 4 were sent"
    )
    assert first_difference(items, changed, ardupilot=False).startswith("item 2 differs")
    home_moved = [replace(items[0], x=0), *items[1:]]
    assert first_difference(items, home_moved, ardupilot=True) is None
    assert first_difference(items, home_moved, ardupilot=False).startswith("item 0 differs")


def test_params_compare_after_float32_rounding():
    item = replace(mission(1)[0], param1=0.1, param2=math.nan)

    assert item_from_message(over_the_wire(item_message(item, 0, 1, 1))).param1 != 0.1
    assert (
        first_difference(
            [item], [item_from_message(over_the_wire(item_message(item, 0, 1, 1)))], ardupilot=False
        )
        is None
    )


@pytest.mark.parametrize(
    ("code", "name"),
    [
        (c, e.name)
        for c, e in mavlink.enums["MAV_MISSION_RESULT"].items()
        if not e.name.endswith("ENUM_END")
    ],
    ids=[
        e.name
        for e in mavlink.enums["MAV_MISSION_RESULT"].values()
        if not e.name.endswith("ENUM_END")
    ],
)
def test_every_mav_mission_result_has_a_member_named_by_it(code, name):
    assert MissionResult.from_mav(code).value == name


@pytest.mark.parametrize(
    ("code", "name"),
    [
        (c, e.name)
        for c, e in mavlink.enums["MAV_RESULT"].items()
        if not e.name.endswith("ENUM_END")
    ],
    ids=[e.name for e in mavlink.enums["MAV_RESULT"].values() if not e.name.endswith("ENUM_END")],
)
def test_every_mav_result_has_a_member_named_by_it(code, name):
    assert CommandResult.from_mav(code).value == name


def test_codes_beyond_the_dialect_are_errors_not_crashes():
    assert MissionResult.from_mav(mavlink.MAV_MISSION_RESULT_ENUM_END) is MissionResult.ERROR
    assert MissionResult.from_mav(200) is MissionResult.ERROR
    assert CommandResult.from_mav(200) is CommandResult.UNKNOWN_RESULT


def test_an_outcome_reads_as_one_line_naming_the_cause():
    outcome = Outcome(
        MissionResult.TIMEOUT, "no request for 9 s after item 3", UploadStep.SEND_ITEMS
    )

    assert str(outcome) == "timeout: no request for 9 s after item 3 [step SEND_ITEMS]"
    assert "\n" not in str(outcome)
    assert not outcome.ok
    assert Outcome(MissionResult.SUCCESS, "").ok
    assert Outcome(CommandResult.ACCEPTED, "").ok
