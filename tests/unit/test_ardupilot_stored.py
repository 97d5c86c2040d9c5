"""What ArduPilot Rover keeps of a mission item (protocol.missions.ardupilot_stored), and the
comparison that decides whether a vessel holds what was sent (item_held, first_difference): on the
missions `mission-planner plan` writes, and through the simulator's boat, which stores them so."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import MissionResult
from mission_planner.mavlink.items import first_difference
from mission_planner.plan import plan_command_run
from protocol.missions import MissionItem, ardupilot_stored, item_held, read_wpl
from tests.support.boat import SimulatedBoat
from tests.support.fake_link import client_for

WAYPOINT, LOITER = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_UNLIM
SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED


@pytest.fixture(scope="module")
def planned(tmp_path_factory) -> dict[str, list[MissionItem]]:
    """asv1's mission as `mission-planner plan --wpl-dir` writes it: a slot mission of the
    built-in paper-single, the horizon path mission of single-beacon."""
    missions = {}
    for scenario in ("paper-single", "single-beacon"):
        directory = tmp_path_factory.mktemp(scenario)
        plan_command_run(scenario, wpl_dir=directory)
        missions[scenario], _ = read_wpl(Path(directory) / "asv1.waypoints")
    return missions


def test_a_rover_keeps_a_slot_mission_without_the_acceptance_radius(planned):
    items = planned["paper-single"]
    assert [item.command for item in items] == [WAYPOINT, LOITER]
    kept = [ardupilot_stored(item) for item in items]

    assert (items[0].param2, kept[0].param2) == (2.0, 0.0)  # AP_Mission keeps only param1
    assert (kept[0].x, kept[0].y, kept[0].frame) == (items[0].x, items[0].y, 3)
    assert kept[1] == items[1]  # the loiter radius, 5 m, a whole number: kept
    assert not kept[0].same_as(items[0])  # what the comparison of every field said: MISMATCH
    assert all(
        item_held(item, held, ardupilot=True) for item, held in zip(items, kept, strict=True)
    )


def test_a_rover_reads_a_path_missions_speeds_back_in_frame_0_and_float32(planned):
    items = planned["single-beacon"]
    speeds = [item for item in items if item.command == SPEED]
    assert len(speeds) == 12 and all(item.frame == mavlink.MAV_FRAME_MISSION for item in speeds)
    kept = ardupilot_stored(speeds[0])

    assert (speeds[0].param2, kept.param2) == (2.000000000001637, 2.0)
    assert (kept.frame, kept.param1, kept.param3) == (0, 1.0, -1.0)
    assert not kept.same_as(speeds[0])
    assert first_difference(
        [MissionItem(WAYPOINT, 0, 0), *items],
        [MissionItem(WAYPOINT, 0, 0), *map(ardupilot_stored, items)],
        ardupilot=False,
    ).startswith("item 1 differs")
    assert (
        first_difference(
            [MissionItem(WAYPOINT, 1, 1), *items],
            [MissionItem(WAYPOINT, 0, 0, frame=0), *map(ardupilot_stored, items)],
            ardupilot=True,
        )
        is None
    )


@pytest.mark.parametrize(
    ("role", "change"),
    [
        ("leg end", {"x": 1}),  # 1e-7 degrees (1 cm) further north
        ("leg end", {"command": LOITER}),
        ("leg end", {"param1": 3.0}),  # a hold of 3 s where none was sent
        ("leg speed", {"param2": 2.01}),  # another leg speed
        ("loiter", {"param3": 6.0}),  # another loiter radius
    ],
    ids=["position", "command", "hold time", "speed", "loiter radius"],
)
def test_a_real_difference_in_a_rover_read_back_is_still_caught(planned, role, change):
    items = planned["single-beacon"]
    first_speed = next(i for i, item in enumerate(items) if item.command == SPEED)
    index = {
        "leg speed": first_speed,
        "leg end": next(i for i in range(first_speed, len(items)) if items[i].command == WAYPOINT),
        "loiter": len(items) - 1,
    }[role]
    assert items[-1].command == LOITER
    held = [ardupilot_stored(item) for item in items]
    changed = {k: held[index].x + v if k == "x" else v for k, v in change.items()}
    held[index] = replace(held[index], **changed)

    assert not item_held(items[index], held[index], ardupilot=True)
    difference = first_difference(
        [MissionItem(WAYPOINT, 0, 0), *items], [MissionItem(WAYPOINT, 0, 0), *held], ardupilot=True
    )
    kept = ardupilot_stored(items[index])
    assert difference.startswith(f"item {index + 1} differs: sent {items[index]}, ")
    assert (f"which ArduPilot keeps as {kept}, " in difference) is (kept != items[index])


@pytest.mark.parametrize(
    ("item", "kept"),
    [
        # a hold of 2.7 s is stored as 2 (uint16 p1), an altitude of 12.345 m as 1234 cm
        (
            MissionItem(WAYPOINT, 1, 2, z=12.345, param1=2.7, param2=2.0, param3=1.0, param4=90.0),
            MissionItem(WAYPOINT, 1, 2, z=12.34000015258789, param1=2.0),
        ),
        (MissionItem(WAYPOINT, 1, 2, frame=2), MissionItem(WAYPOINT, 1, 2, frame=0)),
        (MissionItem(WAYPOINT, 1, 2, frame=6), MissionItem(WAYPOINT, 1, 2, frame=3)),
        (MissionItem(WAYPOINT, 1, 2, frame=11), MissionItem(WAYPOINT, 1, 2, frame=10)),
        (MissionItem(WAYPOINT, 1, 2, autocontinue=False), MissionItem(WAYPOINT, 1, 2)),
        (MissionItem(LOITER, 1, 2, param3=-7.6), MissionItem(LOITER, 1, 2, param3=-7.0)),
        (
            MissionItem(mavlink.MAV_CMD_NAV_LOITER_TURNS, 1, 2, param1=300.0, param3=-300.0),
            MissionItem(mavlink.MAV_CMD_NAV_LOITER_TURNS, 1, 2, param1=255.0, param3=-300.0),
        ),
        (
            MissionItem(mavlink.MAV_CMD_NAV_LOITER_TIME, 1, 2, param1=10.5, param2=4.0),
            MissionItem(mavlink.MAV_CMD_NAV_LOITER_TIME, 1, 2, param1=10.0, param3=1.0),
        ),
        (
            MissionItem(SPEED, 5, 6, z=1.0, frame=2, param1=1.0, param2=0.1, param4=3.0),
            MissionItem(SPEED, 0, 0, frame=0, param1=1.0, param2=0.10000000149011612),
        ),
        (
            MissionItem(mavlink.MAV_CMD_DO_JUMP, 0, 0, frame=2, param1=2.0, param2=-1.0),
            MissionItem(mavlink.MAV_CMD_DO_JUMP, 0, 0, frame=0, param1=2.0, param2=-1.0),
        ),
        # not modelled: params (float32), x, y and z as sent; the frame 0 all non-location get
        (
            MissionItem(mavlink.MAV_CMD_DO_DIGICAM_CONTROL, 1, 2, frame=2, param1=0.5),
            MissionItem(mavlink.MAV_CMD_DO_DIGICAM_CONTROL, 1, 2, frame=0, param1=0.5),
        ),
    ],
    ids=[
        "waypoint",
        "frame mission",
        "frame relative int",
        "frame terrain int",
        "autocontinue",
        "loiter ccw",
        "loiter turns",
        "loiter time",
        "change speed",
        "jump",
        "not modelled",
    ],
)
def test_ardupilot_stored_as_ap_mission_converts_it(item, kept):
    assert ardupilot_stored(item) == kept
    assert ardupilot_stored(kept) == kept  # a second round trip changes nothing


def test_a_nan_yaw_is_not_stored():
    item = MissionItem(WAYPOINT, 1, 2, param4=math.nan)
    assert ardupilot_stored(item) == MissionItem(WAYPOINT, 1, 2)


class LosesTheFinalAck(SimulatedBoat):
    """The simulator's boat behind a radio that loses its MISSION_ACK of an upload."""

    def on_message(self, msg, now):
        return [
            out
            for out in super().on_message(msg, now)
            if not (out.get_type() == "MISSION_ACK" and msg.get_type() == "MISSION_ITEM_INT")
        ]


@pytest.mark.parametrize("boat", [SimulatedBoat, LosesTheFinalAck], ids=["verify", "lost ack"])
def test_the_simulators_rover_read_back_of_a_planned_path_is_identical(planned, boat):
    # `upload --verify`, and an upload whose final ACK was lost, download the mission and compare
    vessel = boat()
    client, _ = client_for(vessel)
    items = planned["single-beacon"]

    outcome = client.upload(items, verify=boat is SimulatedBoat)

    assert outcome.result is MissionResult.SUCCESS, outcome
    held = vessel.autopilot.server.items()[1:]
    waypoints = sum(item.command == WAYPOINT for item in items)
    assert [item.param2 for item in held if item.command == WAYPOINT] == [0.0] * waypoints
    assert {item.frame for item in held if item.command == SPEED} == {0}
    if boat is LosesTheFinalAck:
        assert outcome.detail.endswith("; downloaded back, the vessel holds them")
    else:  # and the home placeholder
        assert outcome.detail == f"vessel accepted {len(items) + 1} items and holds them"
