"""Mission items for a formation slot, and the two mission files ground stations read.

A vessel's mission goes to its slot (MAV_CMD_NAV_WAYPOINT) and then holds it
(MAV_CMD_NAV_LOITER_UNLIM). Positions are WGS84 degrees x 1e7 (the MISSION_ITEM_INT encoding), so
that what is written, uploaded and read back compares exactly.

Frame: MAV_FRAME_GLOBAL_RELATIVE_ALT (3), what QGroundControl writes for ArduPilot; the ``_INT``
frame numbers (5, 6) are deprecated in the MAVLink spec as synonyms of these. A surface vessel's
altitude is 0. :func:`item_message` and :func:`item_from_message` are the MISSION_ITEM_INT
encoding of an item, shared by the planner's client and the simulator's mission server.

Files:
- QGroundControl ``.plan`` (JSON, "fileType": "Plan"): the items without a home item, the home in
  ``plannedHomePosition``.
- ``QGC WPL 110`` (MAVProxy, Mission Planner): tab-separated, line 0 is the home position.

Neither carries the ArduPilot home placeholder as a slot item: the MAVLink client adds item 0 for
ArduPilot vessels at upload time (DESIGN.md, "MAVLink behaviour").
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "DEFAULT_ACCEPTANCE_RADIUS_M",
    "DEFAULT_LOITER_RADIUS_M",
    "FRAME",
    "MissionFileError",
    "MissionItem",
    "deg_to_e7",
    "e7_to_deg",
    "item_from_message",
    "item_message",
    "read_mission",
    "read_qgc_plan",
    "read_wpl",
    "slot_mission",
    "write_qgc_plan",
    "write_wpl",
]

FRAME = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
DEFAULT_ACCEPTANCE_RADIUS_M = 2.0
DEFAULT_LOITER_RADIUS_M = 5.0
_WPL_HEADER = "QGC WPL 110"
_VEHICLE_TYPE = mavlink.MAV_TYPE_SURFACE_BOAT
_FIRMWARE_ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


class MissionFileError(ValueError):
    """A mission file that cannot be read: names the file and, where it can, the line or item."""


def deg_to_e7(degrees: float) -> int:
    """Degrees -> integer degrees x 1e7 (MISSION_ITEM_INT x/y), rounded to nearest."""
    return round(degrees * 1e7)


def e7_to_deg(value_e7: int) -> float:
    """Integer degrees x 1e7 -> degrees."""
    return value_e7 / 1e7


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT, without its sequence number (its place in the list gives that).

    ``x``/``y`` are latitude/longitude in degrees x 1e7; ``z`` is the altitude in metres.
    """

    command: int
    x: int
    y: int
    z: float = 0.0
    frame: int = FRAME
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    autocontinue: bool = True
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @property
    def lat(self) -> float:
        """Latitude in degrees."""
        return e7_to_deg(self.x)

    @property
    def lon(self) -> float:
        """Longitude in degrees."""
        return e7_to_deg(self.y)

    def same_as(self, other: MissionItem, *, tol: float = 1e-4) -> bool:
        """True if both items command the same thing (params compared to ``tol``, NaN == NaN)."""

        def close(a: float, b: float) -> bool:
            return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, abs_tol=tol)

        return (
            self.command == other.command
            and self.frame == other.frame
            and self.x == other.x
            and self.y == other.y
            and self.mission_type == other.mission_type
            and bool(self.autocontinue) == bool(other.autocontinue)
            and all(
                close(a, b)
                for a, b in zip(
                    (self.z, self.param1, self.param2, self.param3, self.param4),
                    (other.z, other.param1, other.param2, other.param3, other.param4),
                    strict=True,
                )
            )
        )


def item_message(
    item: MissionItem,
    seq: int,
    target_system: int,
    target_component: int,
    *,
    current: bool = False,
) -> mavlink.MAVLink_mission_item_int_message:
    """The MISSION_ITEM_INT that carries ``item`` as number ``seq`` of its list."""
    return mavlink.MAVLink_mission_item_int_message(
        target_system,
        target_component,
        seq,
        item.frame,
        item.command,
        1 if current else 0,
        1 if item.autocontinue else 0,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.x,
        item.y,
        item.z,
        item.mission_type,
    )


def item_from_message(msg: mavlink.MAVLink_mission_item_int_message) -> MissionItem:
    """The MissionItem a received MISSION_ITEM_INT carries (its ``seq`` is the caller's business)."""
    return MissionItem(
        command=msg.command,
        x=msg.x,
        y=msg.y,
        z=msg.z,
        frame=msg.frame,
        param1=msg.param1,
        param2=msg.param2,
        param3=msg.param3,
        param4=msg.param4,
        autocontinue=bool(msg.autocontinue),
        mission_type=msg.mission_type,
    )


def slot_mission(
    lat_deg: float,
    lon_deg: float,
    *,
    acceptance_radius_m: float = DEFAULT_ACCEPTANCE_RADIUS_M,
    loiter_radius_m: float = DEFAULT_LOITER_RADIUS_M,
) -> list[MissionItem]:
    """The mission that takes a vessel to its slot and keeps it there.

    NAV_WAYPOINT (param2: acceptance radius, m) then NAV_LOITER_UNLIM (param3: loiter radius, m;
    positive is clockwise). Yaw (param4) is 0, which a boat ignores; NaN ("unchanged" in the spec)
    is avoided because not every ground station reads it back from a file.
    """
    x, y = deg_to_e7(lat_deg), deg_to_e7(lon_deg)
    return [
        MissionItem(
            command=mavlink.MAV_CMD_NAV_WAYPOINT,
            x=x,
            y=y,
            param2=acceptance_radius_m,
        ),
        MissionItem(
            command=mavlink.MAV_CMD_NAV_LOITER_UNLIM,
            x=x,
            y=y,
            param3=loiter_radius_m,
        ),
    ]


def _json_number(value: float) -> float | None:
    return None if math.isnan(value) else value


def _from_json_number(value: object, where: str) -> float:
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MissionFileError(f"{where}: expected a number, got {value!r}")
    return float(value)


def write_qgc_plan(
    path: str | Path,
    items: list[MissionItem],
    *,
    home: tuple[float, float, float],
    cruise_speed_m_s: float = 2.0,
) -> None:
    """Write a QGroundControl ``.plan`` file: ``items`` as SimpleItems, ``home`` (lat, lon, alt)."""
    plan_items = []
    for number, item in enumerate(items, start=1):
        plan_items.append(
            {
                "AMSLAltAboveTerrain": None,
                "Altitude": item.z,
                "AltitudeMode": 1,
                "autoContinue": bool(item.autocontinue),
                "command": item.command,
                "doJumpId": number,
                "frame": item.frame,
                "params": [
                    _json_number(item.param1),
                    _json_number(item.param2),
                    _json_number(item.param3),
                    _json_number(item.param4),
                    item.lat,
                    item.lon,
                    item.z,
                ],
                "type": "SimpleItem",
            }
        )
    document = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "auvloc",
        "mission": {
            "cruiseSpeed": cruise_speed_m_s,
            "firmwareType": _FIRMWARE_ARDUPILOT,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": cruise_speed_m_s,
            "items": plan_items,
            "plannedHomePosition": list(home),
            "vehicleType": _VEHICLE_TYPE,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    Path(path).write_text(json.dumps(document, indent=4) + "\n")


def read_qgc_plan(path: str | Path) -> tuple[list[MissionItem], tuple[float, float, float]]:
    """Read a QGroundControl ``.plan`` file: (items, home as (lat, lon, alt)).

    Only SimpleItems are supported; complex items (surveys, corridor scans) are refused by name.
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MissionFileError(f"{path}: not a readable JSON .plan file: {exc}") from None
    if not isinstance(document, dict) or document.get("fileType") != "Plan":
        raise MissionFileError(f'{path}: not a QGroundControl plan ("fileType" is not "Plan")')
    mission = document.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionFileError(f"{path}: no mission.items list")
    home_raw = mission.get("plannedHomePosition", [0.0, 0.0, 0.0])
    if not (isinstance(home_raw, list) and len(home_raw) == 3):
        raise MissionFileError(f"{path}: mission.plannedHomePosition is not [lat, lon, alt]")
    lat, lon, alt = (_from_json_number(v, f"{path}: plannedHomePosition") for v in home_raw)
    items = []
    for index, raw in enumerate(mission["items"]):
        where = f"{path}: mission.items[{index}]"
        if not isinstance(raw, dict) or raw.get("type") != "SimpleItem":
            kind = raw.get("type") if isinstance(raw, dict) else type(raw).__name__
            raise MissionFileError(f"{where}: unsupported item type {kind!r}")
        params = raw.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            raise MissionFileError(f"{where}: params is not a list of 7")
        values = [_from_json_number(v, f"{where}.params") for v in params]
        command, frame = raw.get("command"), raw.get("frame")
        if not isinstance(command, int) or not isinstance(frame, int):
            raise MissionFileError(f"{where}: command and frame must be integers")
        items.append(
            MissionItem(
                command=command,
                frame=frame,
                param1=values[0],
                param2=values[1],
                param3=values[2],
                param4=values[3],
                x=deg_to_e7(0.0 if math.isnan(values[4]) else values[4]),
                y=deg_to_e7(0.0 if math.isnan(values[5]) else values[5]),
                z=0.0 if math.isnan(values[6]) else values[6],
                autocontinue=bool(raw.get("autoContinue", True)),
            )
        )
    return items, (lat, lon, alt)


def _wpl_number(value: float) -> str:
    return "nan" if math.isnan(value) else repr(float(value))


def write_wpl(
    path: str | Path, items: list[MissionItem], *, home: tuple[float, float, float]
) -> None:
    """Write a ``QGC WPL 110`` file: line 0 the home position, then ``items``."""
    home_item = MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        x=deg_to_e7(home[0]),
        y=deg_to_e7(home[1]),
        z=home[2],
        frame=mavlink.MAV_FRAME_GLOBAL,
    )
    lines = [_WPL_HEADER]
    for seq, item in enumerate([home_item, *items]):
        fields = [
            str(seq),
            "1" if seq == 0 else "0",
            str(item.frame),
            str(item.command),
            _wpl_number(item.param1),
            _wpl_number(item.param2),
            _wpl_number(item.param3),
            _wpl_number(item.param4),
            f"{item.lat:.7f}",
            f"{item.lon:.7f}",
            _wpl_number(item.z),
            "1" if item.autocontinue else "0",
        ]
        lines.append("\t".join(fields))
    Path(path).write_text("\n".join(lines) + "\n")


def read_wpl(path: str | Path) -> tuple[list[MissionItem], tuple[float, float, float]]:
    """Read a ``QGC WPL 110`` file: (items after the home line, home as (lat, lon, alt))."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{path}: cannot read: {exc}") from None
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines or lines[0].strip() != _WPL_HEADER:
        raise MissionFileError(f"{path}: first line is not {_WPL_HEADER!r}")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        fields = line.split()
        if len(fields) != 12:
            raise MissionFileError(f"{path}: line {number}: expected 12 fields, got {len(fields)}")
        try:
            seq, _current, frame, command = (int(v) for v in fields[:4])
            params = [float(v) for v in fields[4:8]]
            lat, lon, alt = (float(v) for v in fields[8:11])
            autocontinue = int(fields[11])
        except ValueError as exc:
            raise MissionFileError(f"{path}: line {number}: {exc}") from None
        if seq != len(rows):
            raise MissionFileError(f"{path}: line {number}: sequence {seq}, expected {len(rows)}")
        rows.append(
            MissionItem(
                command=command,
                frame=frame,
                param1=params[0],
                param2=params[1],
                param3=params[2],
                param4=params[3],
                x=deg_to_e7(lat),
                y=deg_to_e7(lon),
                z=alt,
                autocontinue=bool(autocontinue),
            )
        )
    if not rows:
        raise MissionFileError(f"{path}: no home line")
    home_item = rows[0]
    return rows[1:], (home_item.lat, home_item.lon, home_item.z)


def read_mission(path: str | Path) -> tuple[list[MissionItem], tuple[float, float, float]]:
    """Read either file kind, by its content: (items, home)."""
    path = Path(path)
    try:
        head = path.read_text()[:64].lstrip()
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{path}: cannot read: {exc}") from None
    return read_wpl(path) if head.startswith("QGC WPL") else read_qgc_plan(path)
