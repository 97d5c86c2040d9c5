"""Mission items for a formation slot or a planned path, and the two mission files ground
stations read.

A vessel's mission goes to its slot (MAV_CMD_NAV_WAYPOINT) and then holds it
(MAV_CMD_NAV_LOITER_UNLIM); in horizon mode it follows its path, each leg's waypoint after a
MAV_CMD_DO_CHANGE_SPEED to the leg's speed, and holds the path's last point. Positions are WGS84 degrees x 1e7 (the MISSION_ITEM_INT encoding), so
that what is written, uploaded and read back compares exactly.

Frame: MAV_FRAME_GLOBAL_RELATIVE_ALT (3), what QGroundControl writes for ArduPilot; the ``_INT``
frame numbers (5, 6) are deprecated in the MAVLink spec as synonyms of these. A surface vessel's
altitude is 0. :func:`item_message` and :func:`item_from_message` are the MISSION_ITEM_INT
encoding of an item, shared by the planner's client and the simulator's mission server;
:func:`ardupilot_stored` is what ArduPilot Rover gives back of an uploaded item, and
:func:`item_held` the comparison of a read-back with what was sent.

Files:
- QGroundControl ``.plan`` (JSON, "fileType": "Plan"): the items without a home item, the home in
  ``plannedHomePosition``.
- ``QGC WPL 110`` (MAVProxy, Mission Planner): tab-separated, line 0 is the home position.

Both are read as the tools that write them read them (pymavlink's MAVWPLoader: comments, blank
lines, CRLF; QGroundControl: the older SimpleItem forms), every number checked against what a
MISSION_ITEM_INT carries, errors naming the file's line (or item) and the field.

Neither carries the ArduPilot home placeholder as a slot item: the MAVLink client adds item 0 for
ArduPilot vessels at upload time (docs/design.md, "MAVLink behaviour").
"""

from __future__ import annotations

import json
import math
import re
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.files import InputFileError, check_nesting, read_text

__all__ = [
    "ARDUPILOT_LOCATION_COMMANDS",
    "DEFAULT_ACCEPTANCE_RADIUS_M",
    "DEFAULT_LOITER_RADIUS_M",
    "FRAME",
    "ItemFields",
    "MissionFileError",
    "MissionItem",
    "ardupilot_stored",
    "deg_to_e7",
    "e7_to_deg",
    "is_here",
    "is_nav_command",
    "item_from_message",
    "item_held",
    "item_message",
    "path_mission",
    "read_mission",
    "read_qgc_plan",
    "read_wpl",
    "reported_current",
    "slot_mission",
    "write_qgc_plan",
    "write_wpl",
]

FRAME = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
DEFAULT_ACCEPTANCE_RADIUS_M = 2.0
DEFAULT_LOITER_RADIUS_M = 5.0
MIN_LEG_SPEED_M_S = 0.1
"""The slowest leg speed a path mission asks for (ArduPilot refuses a DO_CHANGE_SPEED near 0)."""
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


class ItemFields(Protocol):
    """What carries a mission item field by field, under MISSION_ITEM_INT's names: the message
    itself, or another client's item (MAVSDK's MissionRaw.MissionItem)."""

    command: int
    x: int
    y: int
    z: float
    frame: int
    param1: float
    param2: float
    param3: float
    param4: float
    autocontinue: int
    mission_type: int


def item_from_message(msg: ItemFields) -> MissionItem:
    """The MissionItem a received MISSION_ITEM_INT carries (its ``seq`` is the caller's business),
    or any item with the message's fields (:class:`ItemFields`)."""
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


def is_nav_command(command: int) -> bool:
    """True for a navigation command (AP_Mission::is_nav_cmd)."""
    return command <= mavlink.MAV_CMD_NAV_LAST or command == mavlink.MAV_CMD_NAV_SET_YAW_SPEED


def reported_current(items: Sequence[MissionItem], seq: int) -> tuple[int, ...]:
    """The items MISSION_CURRENT may name once ArduPilot made item ``seq`` of ``items`` (as on
    the vessel, home placeholder included) current: the first navigation command at or after it,
    and after it any that follow straight on from a waypoint :func:`is_here`.

    ArduPilot reports the navigation command it runs, and runs the do commands before it on the
    way (AP_Mission::set_current_cmd): a mission whose item 1 is a DO_CHANGE_SPEED names item 2.
    A waypoint "here" is reached as soon as it starts, so the report may already name the next
    navigation command (a path mission's item 1 is one: its MISSION_CURRENT names 1, then 3).
    Where a DO_JUMP comes first, or no navigation command follows, ``seq`` itself (the jump's
    target is ArduPilot's to find).
    """
    named: list[int] = []
    for index in range(seq, len(items)):
        item = items[index]
        if item.command == mavlink.MAV_CMD_DO_JUMP:
            break
        if not is_nav_command(item.command):
            continue
        named.append(index)
        if not is_here(item):
            return tuple(named)
    return tuple(named) if named else (seq,)


def is_here(item: MissionItem) -> bool:
    """True for a NAV_WAYPOINT at latitude and longitude 0 without a hold: ArduPilot takes it as
    where the vehicle is when it starts (Location::sanitize), reached at once."""
    return (
        item.command == mavlink.MAV_CMD_NAV_WAYPOINT
        and item.x == 0
        and item.y == 0
        and not item.param1 > 0.0
    )


def path_mission(
    points_deg: list[tuple[float, float]],
    speeds_m_s: list[float],
    *,
    acceptance_radius_m: float = DEFAULT_ACCEPTANCE_RADIUS_M,
    loiter_radius_m: float = DEFAULT_LOITER_RADIUS_M,
) -> list[MissionItem]:
    """The mission that drives a vessel along a planned path and keeps its time.

    ``points_deg`` are the path's (lat, lon) after its start (where the vessel is), one per leg,
    and ``speeds_m_s`` each leg's speed. First a NAV_WAYPOINT "here" (latitude and longitude 0:
    :func:`is_here`), then for each leg MAV_CMD_DO_CHANGE_SPEED (param1 1: ground speed; param2
    the speed, at least MIN_LEG_SPEED_M_S; param3 -1: throttle unchanged) and the NAV_WAYPOINT at
    its end; then NAV_LOITER_UNLIM at the last point.

    ArduPilot runs the do commands between two navigation commands when the first is done, just
    before the second starts (AP_Mission::advance_current_nav_cmd; the ones after a waypoint
    wait until it is reached), so each DO_CHANGE_SPEED sets the speed of the leg after it, and a
    waypoint with a successor is passed, not stopped at. A boat's AUTO starts keeping station
    (ModeAuto::_enter: the Loiter submode), and so does one that holds the end of its last path,
    and a speed change then goes to the station keeping, not to the leg (Rover's
    ModeAuto::set_desired_speed); the waypoint "here" is reached at once and leaves the boat
    driving a leg, so the first leg's speed change comes after it and is taken. A waypoint at the
    path's start instead would turn the boat back to it when it had moved on since the plan.
    """
    if len(points_deg) != len(speeds_m_s) or not points_deg:
        raise ValueError(
            f"a path mission needs one speed per leg and one leg at least, got "
            f"{len(points_deg)} points and {len(speeds_m_s)} speeds"
        )
    items: list[MissionItem] = [
        MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=0, y=0, param2=acceptance_radius_m)
    ]
    for (lat, lon), speed in zip(points_deg, speeds_m_s, strict=True):
        items.append(
            MissionItem(
                command=mavlink.MAV_CMD_DO_CHANGE_SPEED,
                x=0,
                y=0,
                frame=mavlink.MAV_FRAME_MISSION,
                param1=float(mavlink.SPEED_TYPE_GROUNDSPEED),
                param2=max(float(speed), MIN_LEG_SPEED_M_S),
                param3=-1.0,
            )
        )
        items.append(
            MissionItem(
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                x=deg_to_e7(lat),
                y=deg_to_e7(lon),
                param2=acceptance_radius_m,
            )
        )
    last = items[-1]
    items.append(
        MissionItem(
            command=mavlink.MAV_CMD_NAV_LOITER_UNLIM, x=last.x, y=last.y, param3=loiter_radius_m
        )
    )
    return items


# What ArduPilot keeps ----------------------------------------------------------------------------
# AP_Mission stores a mission item in 15 bytes (AP_Mission::Mission_Command: the command, a uint16
# p1 and 12 bytes of content) and a download rebuilds the MISSION_ITEM_INT from that, so the round
# trip drops and rounds fields. ardupilot_stored is that round trip, for a Rover (not Plane) build.

ARDUPILOT_LOCATION_COMMANDS = frozenset(
    getattr(mavlink, f"MAV_CMD_{name}")
    for name in (
        "NAV_WAYPOINT",
        "NAV_LOITER_UNLIM",
        "NAV_LOITER_TURNS",
        "NAV_LOITER_TIME",
        "NAV_LAND",
        "NAV_TAKEOFF",
        "NAV_CONTINUE_AND_CHANGE_ALT",
        "NAV_LOITER_TO_ALT",
        "NAV_SPLINE_WAYPOINT",
        "NAV_GUIDED_ENABLE",
        "DO_SET_HOME",
        "DO_LAND_START",
        "DO_GO_AROUND",
        "DO_SET_ROI",
        "NAV_VTOL_TAKEOFF",
        "NAV_VTOL_LAND",
        "NAV_PAYLOAD_PLACE",
    )
)
"""Commands ArduPilot stores with a location (AP_Mission::stored_in_location): their frame,
latitude, longitude and altitude are kept; any other command's frame reads back as 0."""

_RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
_TERRAIN_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
)
_NO_FRAME = 0
"""The frame of an item without a location, as mission_cmd_to_mavlink_int sets it."""
_Params = tuple[float, float, float, float]


def _float32(value: float) -> float:
    """``value`` as the float32 a MISSION_ITEM_INT and AP_Mission's float fields carry."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def _whole(low: int, high: int) -> Callable[[float], float]:
    """C's float-to-integer conversion into a ``low``..``high`` field: truncated toward zero. Out of
    range, or NaN, C leaves it undefined; here it saturates (NaN: 0), as ARM's VCVT does."""

    def convert(value: float) -> float:
        if math.isnan(value):
            return 0.0
        return float(math.trunc(min(max(value, low), high)))

    return convert


_U8, _I8 = _whole(0, 0xFF), _whole(-0x80, 0x7F)
_U16, _I16 = _whole(0, 0xFFFF), _whole(-0x8000, 0x7FFF)
_I32 = _whole(-(2**31), 2**31 - 1)


def _kept(*fields: Callable[[float], float] | None) -> Callable[[_Params], _Params]:
    """Params stored one field each (None: not stored, reads back 0)."""

    def convert(params: _Params) -> _Params:
        a, b, c, d = (0.0 if f is None else f(v) for f, v in zip(fields, params, strict=True))
        return a, b, c, d

    return convert


def _loiter_unlim(params: _Params) -> _Params:
    # p1 = fabsf(param3) (uint16), loiter_ccw = param3 < 0; back: param3 = p1, negated if ccw.
    radius_m = _U16(abs(params[2]))
    return 0.0, 0.0, -radius_m if params[2] < 0 else radius_m, 0.0


def _loiter_time(params: _Params) -> _Params:
    # p1 = param1 (uint16 s); loiter_ccw = param3 < 0, loiter_xtrack = param4 > 0; back: param3
    # is -1 or 1, param4 0 or 1.
    return _U16(params[0]), 0.0, -1.0 if params[2] < 0 else 1.0, 1.0 if params[3] > 0 else 0.0


def _loiter_turns(params: _Params) -> _Params:
    # Low byte of p1: MIN(255, param1) turns; high byte: |param3| m up to 255, above that
    # MIN(255, |param3| * 0.1) with a flag that multiplies it by 10 on the way back.
    turns = _U16(min(255.0, params[0]))
    radius_m = abs(params[2])
    stored = _U8(radius_m) if radius_m <= 255 else _U8(min(255.0, radius_m * 0.1)) * 10
    return turns, 0.0, -stored if params[2] < 0 else stored, 1.0 if params[3] > 0 else 0.0


_STORED_PARAMS: dict[int, Callable[[_Params], _Params]] = {
    # Rover keeps NAV_WAYPOINT's hold time only (Plane its acceptance and pass radii instead).
    mavlink.MAV_CMD_NAV_WAYPOINT: _kept(_U16, None, None, None),
    mavlink.MAV_CMD_NAV_LOITER_UNLIM: _loiter_unlim,
    mavlink.MAV_CMD_NAV_LOITER_TURNS: _loiter_turns,
    mavlink.MAV_CMD_NAV_LOITER_TIME: _loiter_time,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: _kept(None, None, None, None),
    mavlink.MAV_CMD_NAV_DELAY: _kept(_float32, _I8, _I8, _I8),
    mavlink.MAV_CMD_CONDITION_DELAY: _kept(_float32, None, None, None),
    mavlink.MAV_CMD_CONDITION_DISTANCE: _kept(_float32, None, None, None),
    mavlink.MAV_CMD_DO_JUMP: _kept(_U16, _I16, None, None),
    mavlink.MAV_CMD_DO_CHANGE_SPEED: _kept(_U8, _float32, _float32, None),
    mavlink.MAV_CMD_DO_SET_HOME: _kept(_U16, None, None, None),
    mavlink.MAV_CMD_DO_SET_RELAY: _kept(_U8, _U8, None, None),
    mavlink.MAV_CMD_DO_SET_SERVO: _kept(_U8, _U16, None, None),
    mavlink.MAV_CMD_DO_SET_REVERSE: _kept(_U16, None, None, None),
}
"""How each command's params are stored (Mission_Command's p1 and content fields), for the
commands the simulator's autopilot runs, with servo and relay."""


def ardupilot_stored(item: MissionItem) -> MissionItem:
    """The item as ArduPilot Rover stores and returns it: what a download gives back after
    ``item`` was uploaded (AP_Mission::mavlink_int_to_mission_cmd, then
    AP_Mission::mission_cmd_to_mavlink_int and MissionItemProtocol_Waypoints::get_item).

    - A command with a location (ARDUPILOT_LOCATION_COMMANDS) keeps latitude and longitude (int32
      degrees x 1e7) and its altitude in whole centimetres (``z * 100`` truncated, back as
      ``alt * 0.01``, both in float32); its frame reads back as MAV_FRAME_GLOBAL_RELATIVE_ALT (3)
      if relative (sent as 3 or 6), MAV_FRAME_GLOBAL_TERRAIN_ALT (10) above terrain (10 or 11),
      else MAV_FRAME_GLOBAL (0; sent as 0, 2 or 5).
    - Any other command reads back with frame 0; of the modelled ones, x, y and z read back 0.
    - Params, per command (_STORED_PARAMS): e.g. NAV_WAYPOINT keeps only param1, the hold time,
      in whole seconds (param2-4 read back 0); NAV_LOITER_UNLIM only param3 as a whole number of
      metres with its sign; DO_CHANGE_SPEED param1 as a whole number, param2 and param3 as
      float32 (param4 0). Commands not modelled keep their params (float32) and x, y, z.
    - ``autocontinue`` always reads back 1.

    Only for the flight-plan mission (fence and rally points are stored otherwise); the item is
    one ArduPilot accepts (sim.mission_server.check_item). Item 0, home, ArduPilot overwrites.
    """
    stored = _STORED_PARAMS.get(item.command)
    params = (item.param1, item.param2, item.param3, item.param4)
    param1, param2, param3, param4 = (
        stored(params) if stored is not None else tuple(_float32(v) for v in params)
    )
    x, y, z, frame = item.x, item.y, _float32(item.z), _NO_FRAME
    if item.command in ARDUPILOT_LOCATION_COMMANDS:
        altitude_cm = _I32(_float32(z * 100.0))  # Location::alt, cm
        z = _float32(altitude_cm * _float32(0.01))
        if item.frame in _RELATIVE_FRAMES:
            frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
        elif item.frame in _TERRAIN_FRAMES:
            frame = mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT
        else:
            frame = mavlink.MAV_FRAME_GLOBAL
    elif stored is not None:
        x, y, z = 0, 0, 0.0
    return replace(
        item,
        x=x,
        y=y,
        z=z,
        frame=frame,
        param1=param1,
        param2=param2,
        param3=param3,
        param4=param4,
        autocontinue=True,
    )


def item_held(sent: MissionItem, held: MissionItem, *, ardupilot: bool) -> bool:
    """True if a vessel that reads back ``held`` holds the item ``sent``.

    MissionItem.same_as compares them (positions exactly, params to its tolerance: they travel as
    float32). An ArduPilot vessel keeps only part of an item (ardupilot_stored: Rover drops
    NAV_WAYPOINT's acceptance radius, reads DO_CHANGE_SPEED back in frame 0, keeps whole seconds
    and metres), so for ``ardupilot`` the item is held if it reads back as ArduPilot stores it,
    or as sent (firmware that keeps every field). Another command, position, hold time, speed or
    loiter radius still differs.
    """
    if held.same_as(sent):
        return True
    return ardupilot and held.same_as(ardupilot_stored(sent))


def _json_number(value: float) -> float | None:
    return None if math.isnan(value) else value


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


# Reading ----------------------------------------------------------------------------------------
# Both readers take what QGroundControl, MAVProxy (pymavlink's MAVWPLoader) and ArduPilot's autotest
# write, check every number against what a MISSION_ITEM_INT can carry, and name the line (WPL) or
# the item (.plan) and the field of the first problem.

_ACCEPTED = (
    "missions are read from QGC WPL 110 files (.waypoints, .txt) and QGroundControl .plan files"
)
_GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
_FLOAT32_MAX = 3.4028234663852886e38
_INT32_MAX = 2**31 - 1
_FENCE_COMMANDS = range(
    mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT, mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION + 1
)
_WPL_FIELDS = (
    "seq",
    "current",
    "frame",
    "command",
    "param1",
    "param2",
    "param3",
    "param4",
    "latitude",
    "longitude",
    "altitude",
    "autocontinue",
)
_WPL_INTEGERS = frozenset({"seq", "current", "frame", "command", "autocontinue"})


class _FieldError(Exception):
    """A bad value: the field it is in and what is wrong (the caller adds the file and line)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")


def _read_text(path: Path) -> str:
    """The text of a mission file (the one place both readers read one), through the project's
    safe reader: a regular file, at most 4 MiB, UTF-8 or UTF-16, without its byte-order mark
    (protocol.files)."""
    try:
        return read_text(path)
    except InputFileError as exc:
        raise MissionFileError(str(exc)) from None


def _lines(text: str) -> list[str]:
    """The file's lines as an editor numbers them (LF or CRLF)."""
    return [line.removesuffix("\r") for line in text.split("\n")]


def _integer(value: object, field: str, maximum: int) -> int:
    """An integer 0..maximum (a JSON number that is a whole number)."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise _FieldError(field, f"{value!r} is not an integer")
    if not 0 <= value <= maximum:
        raise _FieldError(field, f"{value} is out of range 0..{maximum}")
    return value


def _number(value: object, field: str, *, nan_ok: bool, float32: bool = True) -> float:
    """A finite float (one that fits MISSION_ITEM_INT's float32 fields, if ``float32``); NaN (JSON
    null) is the MAVLink spec's "unset" and is allowed only where ``nan_ok``."""
    if value is None and nan_ok:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _FieldError(field, f"{value!r} is not a number")
    try:
        value = float(value)
    except OverflowError:  # an integer written out beyond any float
        raise _FieldError(field, "an integer beyond any float is not a number here") from None
    if math.isnan(value):
        if nan_ok:
            return value
        raise _FieldError(field, "NaN: a MISSION_ITEM_INT needs a number here")
    if math.isinf(value):
        raise _FieldError(field, f"{value} is not a finite number")
    if float32 and abs(value) > _FLOAT32_MAX:
        raise _FieldError(field, f"{value:g} does not fit MISSION_ITEM_INT's float32")
    return value


def _wpl_value(text: str, field: str) -> int | float:
    """One field of a WPL line as its number: integers for the ids and flags, floats else."""
    try:
        return int(text) if field in _WPL_INTEGERS else float(text)
    except ValueError:
        kind = "an integer" if field in _WPL_INTEGERS else "a number"
        raise _FieldError(field, f"{text!r} is not {kind}") from None


def _coordinate(value: object, field: str, limit_deg: float, global_frame: bool) -> int:
    """Degrees (in a global frame within +-limit_deg) as MISSION_ITEM_INT's int32 x 1e7."""
    degrees = _number(value, field, nan_ok=False, float32=False)
    if global_frame and abs(degrees) > limit_deg:
        raise _FieldError(field, f"{degrees:g} is beyond +-{limit_deg:g} degrees")
    scaled = deg_to_e7(degrees)
    if abs(scaled) > _INT32_MAX:
        raise _FieldError(field, f"{degrees:g} x 1e7 does not fit MISSION_ITEM_INT's int32")
    return scaled


def _item(
    *,
    command: object,
    frame: object,
    params: list[tuple[object, str]],
    autocontinue: bool,
) -> MissionItem:
    """One checked MissionItem from its raw values; ``params`` are the seven (value, field name)."""
    command_id = _integer(command, "command", 0xFFFF)
    frame_id = _integer(frame, "frame", 0xFF)
    first_four = [_number(value, field, nan_ok=True) for value, field in params[:4]]
    (lat, lat_field), (lon, lon_field), (alt, alt_field) = params[4:]
    global_frame = frame_id in _GLOBAL_FRAMES
    return MissionItem(
        command=command_id,
        frame=frame_id,
        param1=first_four[0],
        param2=first_four[1],
        param3=first_four[2],
        param4=first_four[3],
        x=_coordinate(lat, lat_field, 90.0, global_frame),
        y=_coordinate(lon, lon_field, 180.0, global_frame),
        z=_number(alt, alt_field, nan_ok=False),
        autocontinue=autocontinue,
    )


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return str(command) if entry is None else f"{command} ({entry.name})"


def _not_a_mission_kind(path: Path, items: list[tuple[int, MissionItem]]) -> None:
    """MissionFileError if the file holds fence or rally points (MAVProxy saves those as QGC WPL
    110 too): they go to another store of the vehicle than its mission."""
    for where, item in items:
        if item.command in _FENCE_COMMANDS or item.command == mavlink.MAV_CMD_NAV_RALLY_POINT:
            kind = "fence" if item.command in _FENCE_COMMANDS else "rally point"
            raise MissionFileError(
                f"{path}: line {where}: command {_command_name(item.command)} is a {kind} item: "
                f"this is a {kind} file (as MAVProxy saves one), not a mission; {_ACCEPTED}"
            )


def _what_text_is(path: Path, text: str) -> MissionFileError:
    """The error for a file that is neither QGC WPL 110 nor JSON: what it looks like instead."""
    first = _first_line(text)
    if not first:
        what = "holds nothing but blank or comment lines"
    elif first.startswith("QGC WPL"):
        what = f"is {first!r}, a waypoint file version this does not read"
    elif first.split()[0].upper() == "RALLY":
        what = "is a MAVProxy rally point file (RALLY lines), not a mission"
    elif re.fullmatch(r"[-+0-9.eE]+\s+[-+0-9.eE]+", first):
        what = "is a MAVProxy fence file (one latitude longitude pair a line), not a mission"
    else:
        what = f"is neither QGC WPL 110 nor JSON (its first line is {first[:40]!r})"
    return MissionFileError(f"{path}: {what}; {_ACCEPTED}")


def _first_line(text: str) -> str:
    """The first line that is neither blank nor a comment, stripped."""
    return next(
        (line.strip() for line in _lines(text) if line.strip() and not _is_comment(line)), ""
    )


def _is_comment(line: str) -> bool:
    return line.lstrip().startswith("#")


def _looks_like_json(text: str) -> bool:
    return text.lstrip().startswith("{")


def _parse_wpl(path: Path, text: str) -> tuple[list[MissionItem], tuple[float, float, float]]:
    # As pymavlink's MAVWPLoader: '#' lines and blank lines are skipped, fields split on any
    # whitespace (QGroundControl writes tabs), and line 0 (seq 0) is the home position.
    numbered = [
        (number, line.strip())
        for number, line in enumerate(_lines(text), start=1)
        if line.strip() and not _is_comment(line)
    ]
    if not numbered or numbered[0][1] != _WPL_HEADER:
        raise _what_text_is(path, text)
    rows: list[tuple[int, MissionItem]] = []
    for number, line in numbered[1:]:
        fields = line.split()
        if len(fields) != len(_WPL_FIELDS):
            raise MissionFileError(
                f"{path}: line {number}: expected {len(_WPL_FIELDS)} fields "
                f"({' '.join(_WPL_FIELDS)}), got {len(fields)}"
            )
        try:
            values = {
                field: _wpl_value(text, field)
                for field, text in zip(_WPL_FIELDS, fields, strict=True)
            }
            seq = _integer(values["seq"], "seq", 0xFFFF)
            if seq != len(rows):
                raise _FieldError("seq", f"{seq}, expected {len(rows)}")
            _integer(values["current"], "current", 0xFF)
            item = _item(
                command=values["command"],
                frame=values["frame"],
                params=[(values[field], field) for field in _WPL_FIELDS[4:11]],
                autocontinue=bool(_integer(values["autocontinue"], "autocontinue", 0xFF)),
            )
        except _FieldError as exc:
            raise MissionFileError(f"{path}: line {number}: {exc}") from None
        rows.append((number, item))
    _not_a_mission_kind(path, rows)
    if not rows:
        raise MissionFileError(
            f"{path}: no home line (line 0 of a QGC WPL 110 mission is the home position)"
        )
    home = rows[0][1]
    return [item for _, item in rows[1:]], (home.lat, home.lon, home.z)


def _plan_params(raw: dict, where: str) -> list[tuple[object, str]]:
    """The seven params of a SimpleItem with their field names, in any form QGroundControl loads:
    ``params`` of 7; or (older) ``params`` of 4 and ``coordinate`` [lat, lon, alt]; or (oldest,
    "missionItem") ``param1``..``param4`` and ``coordinate``."""
    coordinate = raw.get("coordinate")
    if coordinate is None:
        params = raw.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            raise MissionFileError(f"{where}: params is not a list of 7")
        names = ["param1", "param2", "param3", "param4", "latitude", "longitude", "altitude"]
        return [(value, f"params[{i}] ({names[i]})") for i, value in enumerate(params)]
    if not (isinstance(coordinate, list) and len(coordinate) == 3):
        raise MissionFileError(f"{where}: coordinate is not [lat, lon, alt]")
    if "params" in raw:
        params = raw["params"]
        if not (isinstance(params, list) and len(params) == 4):
            raise MissionFileError(f"{where}: with a coordinate, params is a list of 4")
        first = [(value, f"params[{i}]") for i, value in enumerate(params)]
    else:
        missing = [f"param{i}" for i in range(1, 5) if f"param{i}" not in raw]
        if missing:
            raise MissionFileError(f"{where}: neither params nor {', '.join(missing)}")
        first = [(raw[f"param{i}"], f"param{i}") for i in range(1, 5)]
    names = ["latitude", "longitude", "altitude"]
    return first + [(coordinate[i], f"coordinate[{i}] ({names[i]})") for i in range(3)]


def _parse_qgc_plan(path: Path, text: str) -> tuple[list[MissionItem], tuple[float, float, float]]:
    try:
        document = json.loads(text)
        check_nesting(document, path)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{path}: line {exc.lineno}: not valid JSON: {exc.msg}") from None
    except ValueError as exc:  # an integer longer than Python converts (4300 digits)
        raise MissionFileError(f"{path}: not a .plan file: {exc}") from None
    except InputFileError as exc:
        raise MissionFileError(str(exc)) from None
    except RecursionError:
        raise MissionFileError(f"{path}: nested too deep to be a .plan file") from None
    if not isinstance(document, dict) or document.get("fileType") != "Plan":
        raise MissionFileError(f'{path}: not a QGroundControl plan ("fileType" is not "Plan")')
    mission = document.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise MissionFileError(f"{path}: no mission.items list")
    home_raw = mission.get("plannedHomePosition", [0.0, 0.0, 0.0])
    if not (isinstance(home_raw, list) and len(home_raw) == 3):
        raise MissionFileError(f"{path}: mission.plannedHomePosition is not [lat, lon, alt]")
    try:
        home = (
            e7_to_deg(_coordinate(home_raw[0], "[0] (latitude)", 90.0, True)),
            e7_to_deg(_coordinate(home_raw[1], "[1] (longitude)", 180.0, True)),
            _number(home_raw[2], "[2] (altitude)", nan_ok=False),
        )
    except _FieldError as exc:
        raise MissionFileError(f"{path}: mission.plannedHomePosition{exc}") from None
    items = []
    for index, raw in enumerate(mission["items"]):
        where = f"{path}: mission.items[{index}]"
        kind = raw.get("type") if isinstance(raw, dict) else type(raw).__name__
        if kind == "ComplexItem":
            raise MissionFileError(
                f"{where}: a ComplexItem (complexItemType {raw.get('complexItemType')!r}), which "
                "QGroundControl turns into waypoints only as it sends the mission: upload it from "
                "QGroundControl, or read it back from the vehicle and save that plan"
            )
        if kind not in ("SimpleItem", "missionItem"):
            raise MissionFileError(f"{where}: unsupported item type {kind!r}")
        autocontinue = raw.get("autoContinue", True)
        if not isinstance(autocontinue, bool):
            raise MissionFileError(f"{where}: autoContinue: {autocontinue!r} is not true or false")
        try:
            items.append(
                _item(
                    command=raw.get("command"),
                    frame=raw.get("frame"),
                    params=_plan_params(raw, where),
                    autocontinue=autocontinue,
                )
            )
        except _FieldError as exc:
            raise MissionFileError(f"{where}.{exc}") from None
    _not_a_mission_kind(path, [(index, item) for index, item in enumerate(items)])
    return items, home


def read_qgc_plan(path: str | Path) -> tuple[list[MissionItem], tuple[float, float, float]]:
    """Read a QGroundControl ``.plan`` file: (items, home as (lat, lon, alt)).

    SimpleItems in every form QGroundControl loads; a ComplexItem (survey, corridor scan,
    structure scan) is refused naming it and its ``complexItemType``.
    """
    path = Path(path)
    text = _read_text(path)
    if not _looks_like_json(text):
        if _first_line(text) == _WPL_HEADER:
            raise MissionFileError(f"{path}: a QGC WPL 110 file, not a QGroundControl .plan")
        raise _what_text_is(path, text)
    return _parse_qgc_plan(path, text)


def read_wpl(path: str | Path) -> tuple[list[MissionItem], tuple[float, float, float]]:
    """Read a ``QGC WPL 110`` file: (items after the home line, home as (lat, lon, alt))."""
    path = Path(path)
    text = _read_text(path)
    if _looks_like_json(text):
        raise MissionFileError(f"{path}: a JSON file (a QGroundControl .plan?), not QGC WPL 110")
    return _parse_wpl(path, text)


def read_mission(path: str | Path) -> tuple[list[MissionItem], tuple[float, float, float]]:
    """Read either file kind, by its content: (items, home)."""
    path = Path(path)
    text = _read_text(path)
    if _looks_like_json(text):
        return _parse_qgc_plan(path, text)
    return _parse_wpl(path, text)
