"""Test missions: slot missions, fences and rally points around (47, 8)."""

from __future__ import annotations

import math
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem, deg_to_e7, slot_mission


def mission(n_slots: int = 5, *, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list:
    """``2 * n_slots`` items: waypoint + loiter per slot, slots 10 m apart northwards."""
    items = []
    for k in range(n_slots):
        for item in slot_mission(47.0 + k * 1e-4, 8.0 + k * 3e-7):
            items.append(replace(item, mission_type=mission_type, param1=k / 3))
    return items


def fence(n: int = 4, *, mission_type: int = mavlink.MAV_MISSION_TYPE_FENCE) -> list:
    """A polygon fence (or rally points) of ``n`` vertices around (47, 8)."""
    command = (
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
        if mission_type == mavlink.MAV_MISSION_TYPE_FENCE
        else mavlink.MAV_CMD_NAV_RALLY_POINT
    )
    return [
        MissionItem(
            command=command,
            x=deg_to_e7(47.0 + 1e-3 * math.cos(2 * math.pi * k / n)),
            y=deg_to_e7(8.0 + 1e-3 * math.sin(2 * math.pi * k / n)),
            frame=mavlink.MAV_FRAME_GLOBAL,
            param1=float(n) if mission_type == mavlink.MAV_MISSION_TYPE_FENCE else 0.0,
            mission_type=mission_type,
        )
        for k in range(n)
    ]
