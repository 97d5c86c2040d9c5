"""Mission items for a vessel: the ArduPilot home placeholder, and the comparison behind "does the
vessel hold the mission we sent" (the MISSION_ITEM_INT encoding is protocol.missions').

All pure: no I/O, no state.

References
----------
docs/design.md, "MAVLink behaviour" (ArduPilot treats item 0 as home); protocol/missions.py (MissionItem,
and ardupilot_stored: what ArduPilot keeps of an item).
"""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem, ardupilot_stored, item_held

__all__ = [
    "first_difference",
    "needs_home_placeholder",
    "with_home_placeholder",
    "without_home_placeholder",
]


def needs_home_placeholder(autopilot: int | None, mission_type: int) -> bool:
    """True if the vessel takes item 0 of its mission as home: ArduPilot, flight-plan missions only."""
    return (
        autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        and mission_type == mavlink.MAV_MISSION_TYPE_MISSION
    )


def with_home_placeholder(
    items: Sequence[MissionItem],
    *,
    autopilot: int | None,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    home_e7: tuple[int, int] | None = None,
) -> list[MissionItem]:
    """The items to upload to a vessel whose HEARTBEAT names ``autopilot``.

    ArduPilot overwrites item 0 of a flight-plan mission with its home position, so for it the
    slot items go after a placeholder: a NAV_WAYPOINT at ``home_e7`` (lat, lon in degrees x 1e7,
    e.g. the vessel's present position), or at the first item's position when that is not known.
    Other autopilots, fence and rally lists, and empty missions get the items unchanged.
    """
    if not items or not needs_home_placeholder(autopilot, mission_type):
        return list(items)
    x, y = home_e7 if home_e7 is not None else (items[0].x, items[0].y)
    placeholder = MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT, x=x, y=y, frame=mavlink.MAV_FRAME_GLOBAL
    )
    return [placeholder, *items]


def without_home_placeholder(
    items: Sequence[MissionItem],
    *,
    autopilot: int | None,
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
) -> list[MissionItem]:
    """The slot items of a mission downloaded from a vessel: item 0 dropped where it is home."""
    if items and needs_home_placeholder(autopilot, mission_type):
        return list(items[1:])
    return list(items)


def first_difference(
    expected: Sequence[MissionItem], actual: Sequence[MissionItem], *, ardupilot: bool
) -> str | None:
    """None if ``actual`` holds the same mission as ``expected``, else what differs first.

    Items are compared with protocol.missions.item_held. ``ardupilot``: an ArduPilot
    flight-plan mission (needs_home_placeholder): item 0, which ArduPilot overwrites with its
    home, is left out, and each item is compared with what ArduPilot keeps of it, which the
    difference names where it is not what was sent.
    """
    if len(expected) != len(actual):
        return f"vessel holds {len(actual)} items, {len(expected)} were sent"
    first = 1 if ardupilot else 0
    for seq in range(first, len(expected)):
        sent, held = expected[seq], actual[seq]
        if item_held(sent, held, ardupilot=ardupilot):
            continue
        kept = ardupilot_stored(sent)
        if ardupilot and kept != sent:
            return (
                f"item {seq} differs: sent {sent}, which ArduPilot keeps as {kept}, "
                f"vessel holds {held}"
            )
        return f"item {seq} differs: sent {sent}, vessel holds {held}"
    return None
