"""A simulated ArduPilot Rover boat's autopilot, as a pure object over the vessel model.

:class:`RoverAutopilot` speaks MAVLink like an ArduPilot Rover boat, and says what the hull should
do (:class:`Guidance`). It takes messages and times and returns messages; it owns no socket and no
clock. :meth:`~RoverAutopilot.handle` answers one incoming message; :meth:`~RoverAutopilot.update`
runs once per simulator tick with the vessel's GPS fix: mission progress, then the telemetry that
is due. Sim time drives the vehicle (time_boot_ms, hold times, telemetry rates); link time drives
the mission protocol's timeouts, since those are about the link and not about the simulated world.

What it does, as ArduPilot Rover 4.x does for a boat (FRAME_CLASS = boat):
- HEARTBEAT (MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA, Rover custom modes: MANUAL 0,
  HOLD 4, LOITER 5, AUTO 10, GUIDED 15; base_mode with CUSTOM_MODE_ENABLED and SAFETY_ARMED),
  SYS_STATUS, GLOBAL_POSITION_INT and MISSION_CURRENT streamed; SET_MESSAGE_INTERVAL changes rates.
- COMMAND_LONG and COMMAND_INT: DO_SET_MODE, MISSION_START, DO_SET_MISSION_CURRENT,
  COMPONENT_ARM_DISARM, REQUEST_MESSAGE (AUTOPILOT_VERSION, HOME_POSITION and the streamed
  messages), REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION, SET_MESSAGE_INTERVAL, each
  answered by COMMAND_ACK; any other command: MAV_RESULT_UNSUPPORTED. SET_MODE, MISSION_SET_CURRENT.
- The mission protocol (sim.mission_server); home is mission item 0 and is reset on arming.
- Modes: MANUAL and HOLD do not drive (a boat drifts); LOITER keeps station where it was entered;
  GUIDED goes to the last SET_POSITION_TARGET_GLOBAL_INT position and keeps station there; AUTO
  runs the mission and cannot be entered without one ("No Mission. Can't set AUTO.").
- AUTO: NAV_WAYPOINT (param1 hold time s, param2 acceptance radius m, default WP_RADIUS) is
  complete when reached and held: MISSION_ITEM_REACHED, then the next item. NAV_LOITER_UNLIM
  (param3 radius m, default LOIT_RADIUS) drives there, says "Reached waypoint", and keeps station
  for ever: like ArduPilot it never completes and sends no MISSION_ITEM_REACHED. After the last
  item the boat stops (MIS_DONE_BEHAVE = HOLD). A new mission uploaded while driving to an item
  restarts that item from the new mission; while keeping station it does not (ArduPilot), so a
  planner restarts it with DO_SET_MISSION_CURRENT. Entering AUTO resumes the current item.
- A disarmed boat runs its logic but does not drive.

References
----------
DESIGN.md, "MAVLink behaviour"; ArduPilot Rover documentation (flight modes, LOIT_RADIUS,
WP_RADIUS, MIS_DONE_BEHAVE) and Rover/mode_auto.cpp (behaviour, not code); mavlink.io, "Mission
Protocol", "Command Protocol", "Message Interval Protocol".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.geo import Datum, enu2geodetic, geodetic2enu
from protocol.missions import MissionItem, deg_to_e7
from sim.mission_server import MissionServer, Outgoing, Peer
from sim.vessel import GuidanceKind

__all__ = [
    "DEFAULT_INTERVALS_S",
    "AutopilotConfig",
    "Fix",
    "Guidance",
    "RoverAutopilot",
    "RoverMode",
]


class RoverMode(IntEnum):
    """ArduPilot Rover custom mode numbers (HEARTBEAT.custom_mode) that this boat supports."""

    MANUAL = 0
    HOLD = 4
    LOITER = 5
    AUTO = 10
    GUIDED = 15


DEFAULT_INTERVALS_S: dict[int, float | None] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: None,
}
"""Telemetry streamed by default, seconds between messages (None: only on request)."""

FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
"""Rover 4.5.7 official, encoded as AUTOPILOT_VERSION.flight_sw_version."""
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
_POSITION_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
)
_TARGET_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
_MISSION_MESSAGES = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_WRITE_PARTIAL_LIST",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
    }
)


@dataclass(frozen=True)
class AutopilotConfig:
    """One boat's MAVLink ids and the autopilot parameters it uses.

    ``cruise_speed`` m/s (WP_SPEED), ``loiter_radius_m`` (LOIT_RADIUS), ``waypoint_radius_m``
    (WP_RADIUS), ``mission_capacity`` items per mission store.
    """

    sysid: int
    compid: int = 1
    cruise_speed: float = 2.0
    loiter_radius_m: float = 2.0
    waypoint_radius_m: float = 2.0
    mission_capacity: int = 500


@dataclass(frozen=True)
class Fix:
    """What the autopilot knows of its boat: GPS position (ENU m, and WGS84 degrees when the
    caller has converted it: None otherwise), velocity over ground (m/s), heading (degrees
    clockwise from north)."""

    east: float
    north: float
    lat: float | None
    lon: float | None
    ve: float
    vn: float
    heading_deg: float


@dataclass(frozen=True)
class Guidance:
    """What the autopilot asks of the hull: a GuidanceKind, a point (ENU m), a radius (m)."""

    kind: GuidanceKind
    east: float = 0.0
    north: float = 0.0
    radius_m: float = 0.0


@dataclass
class _Destination:
    """Where the boat is going: a point, when it counts as reached, and what to do then.

    ``seq`` is the mission item (None outside AUTO); ``fast`` drives through the point without
    slowing; ``hold_s`` is how long to keep station once there before the item is complete.
    """

    east: float
    north: float
    acceptance_m: float
    loiter_radius_m: float
    seq: int | None = None
    command: int = mavlink.MAV_CMD_NAV_WAYPOINT
    fast: bool = False
    hold_s: float = 0.0
    reached_at_s: float | None = None


class RoverAutopilot:
    """The autopilot of one simulated boat (see the module docstring for its behaviour).

    Parameters
    ----------
    config : AutopilotConfig
        Its ids and parameters.
    datum : protocol.geo.Datum
        The ENU origin, to turn mission positions into ENU metres.
    fix : Fix
        Its first GPS fix; home is set there.
    """

    def __init__(self, config: AutopilotConfig, datum: Datum, fix: Fix) -> None:
        self.config = config
        self.datum = datum
        self.mode = RoverMode.MANUAL
        self.armed = False
        self.server = MissionServer(config.sysid, config.compid, capacity=config.mission_capacity)
        self._fix = fix
        self._seq = 0
        self._complete = False
        self._destination: _Destination | None = None
        self._intervals_s = dict(DEFAULT_INTERVALS_S)
        self._next_due_s = dict.fromkeys(self._intervals_s, 0.0)
        self._events: list[Outgoing] = []
        self._builders: dict[int, Callable[[float], Any]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        self._set_home()
        self._mission_revision = self.server.revision

    def position_due(self, sim_time_s: float) -> bool:
        """True if :meth:`update` at ``sim_time_s`` will report the position (it needs WGS84)."""
        interval = self._intervals_s[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        due = self._next_due_s[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        return interval is not None and sim_time_s >= due

    @property
    def mission_seq(self) -> int:
        """The current mission item (0: none started)."""
        return self._seq

    @property
    def guidance(self) -> Guidance:
        """What the hull should do now."""
        destination = self._destination
        if not self.armed or destination is None:
            return Guidance(GuidanceKind.STOP)
        if destination.reached_at_s is not None:
            return Guidance(
                GuidanceKind.LOITER,
                destination.east,
                destination.north,
                destination.loiter_radius_m,
            )
        kind = GuidanceKind.GOTO if destination.fast else GuidanceKind.GOTO_STOP
        return Guidance(kind, destination.east, destination.north)

    def handle(
        self, msg: Any, link: Hashable, sim_time_s: float, link_time_s: float
    ) -> list[Outgoing]:
        """The replies to one message that arrived on ``link``; messages for others are ignored."""
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, self.config.sysid) or target_component not in (
            0,
            self.config.compid,
        ):
            return []
        peer = Peer(link, msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        out: list[Outgoing] = []
        if kind in _MISSION_MESSAGES:
            self.server.current_seq = self._seq
            out = self.server.handle(msg, peer, link_time_s)
        elif kind == "MISSION_CLEAR_ALL":
            out = self._clear_all(msg, peer, link_time_s)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            out = self._command(msg, peer, sim_time_s)
        elif kind == "SET_MODE":
            result = self._set_mode_flags(msg.base_mode, msg.custom_mode, sim_time_s)
            out = [self._command_ack(peer, mavlink.MAVLINK_MSG_ID_SET_MODE, result)]
        elif kind == "MISSION_SET_CURRENT":
            self._set_current(msg.seq, sim_time_s)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._guided_target(msg)
        if self.server.revision != self._mission_revision:
            self._mission_revision = self.server.revision
            self._mission_changed(sim_time_s)
        return out + self._drain_events()

    def update(self, fix: Fix, sim_time_s: float, link_time_s: float) -> list[Outgoing]:
        """One tick with the latest GPS fix: mission progress, protocol timeouts, telemetry due."""
        self._fix = fix
        if self.mode == RoverMode.AUTO:
            self._run_mission(sim_time_s)
        elif self._destination is not None:
            self._check_reached(self._destination, sim_time_s)
        out = self.server.poll(link_time_s)
        for msg_id, interval in self._intervals_s.items():
            if interval is None or sim_time_s < self._next_due_s[msg_id]:
                continue
            due = self._next_due_s[msg_id] + interval
            self._next_due_s[msg_id] = due if due > sim_time_s else sim_time_s + interval
            out.append(Outgoing(None, self._build(msg_id, sim_time_s)))
        return self._drain_events() + out

    # -- messages -------------------------------------------------------------------------------

    def _build(self, msg_id: int, sim_time_s: float) -> Any:
        return self._builders[msg_id](sim_time_s)

    def _heartbeat(self, _sim_time_s: float) -> Any:
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode == RoverMode.MANUAL:
            base_mode |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in (RoverMode.AUTO, RoverMode.GUIDED, RoverMode.LOITER):
            base_mode |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SURFACE_BOAT,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            int(self.mode),
            mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY,
            3,
        )

    def _sys_status(self, _sim_time_s: float) -> Any:
        return mavlink.MAVLink_sys_status_message(
            SENSORS, SENSORS, SENSORS, 0, 12600, -1, 100, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def _fix_geodetic(self) -> tuple[float, float]:
        """The fix's (latitude, longitude) in degrees, converted here if the caller did not."""
        fix = self._fix
        if fix.lat is not None and fix.lon is not None:
            return fix.lat, fix.lon
        lat, lon = enu2geodetic(fix.east, fix.north, self.datum)
        return float(lat), float(lon)

    def _global_position_int(self, sim_time_s: float) -> Any:
        fix = self._fix
        lat, lon = self._fix_geodetic()
        return mavlink.MAVLink_global_position_int_message(
            _time_boot_ms(sim_time_s),
            deg_to_e7(lat),
            deg_to_e7(lon),
            round(self.datum.alt * 1000.0),
            0,
            round(fix.vn * 100.0),
            round(fix.ve * 100.0),
            0,
            round(fix.heading_deg * 100.0) % 36000,
        )

    def _mission_current(self, _sim_time_s: float) -> Any:
        count = len(self.server.items())
        if count <= 1:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self._complete:
            state = mavlink.MISSION_STATE_COMPLETE
        elif self.mode == RoverMode.AUTO:
            state = mavlink.MISSION_STATE_ACTIVE
        elif self._seq == 0:
            state = mavlink.MISSION_STATE_NOT_STARTED
        else:
            state = mavlink.MISSION_STATE_PAUSED
        return mavlink.MAVLink_mission_current_message(
            self._seq,
            count - 1 if count > 1 else 0xFFFF,
            state,
            1 if self.mode == RoverMode.AUTO else 2,
        )

    def _home_position(self, sim_time_s: float) -> Any:
        home = self.server.home
        assert home is not None  # set in __init__
        return mavlink.MAVLink_home_position_message(
            home.x,
            home.y,
            round(home.z * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            round(sim_time_s * 1e6),
        )

    def _autopilot_version(self, _sim_time_s: float) -> Any:
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES,
            FLIGHT_SW_VERSION,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            self.config.sysid,
            [0] * 18,
        )

    def _statustext(self, severity: int, text: str) -> None:
        self._events.append(
            Outgoing(None, mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))
        )

    def _mission_current_now(self, sim_time_s: float) -> None:
        self._events.append(Outgoing(None, self._mission_current(sim_time_s)))

    def _drain_events(self) -> list[Outgoing]:
        events, self._events = self._events, []
        return events

    def _command_ack(self, peer: Peer, command: int, result: int) -> Outgoing:
        return Outgoing(
            peer.link,
            mavlink.MAVLink_command_ack_message(command, result, 0, 0, peer.sysid, peer.compid),
        )

    # -- commands -------------------------------------------------------------------------------

    def _command(self, msg: Any, peer: Peer, sim_time_s: float) -> list[Outgoing]:
        command = msg.command
        p1, p2 = msg.param1, msg.param2
        replies: list[Any] = []
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            result = self._set_mode_flags(int(p1), int(p2), sim_time_s)
        elif command == mavlink.MAV_CMD_MISSION_START:
            result = self._mission_start(int(p1), sim_time_s)
        elif command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            accepted = self._set_current(int(p1), sim_time_s)
            result = mavlink.MAV_RESULT_ACCEPTED if accepted else mavlink.MAV_RESULT_DENIED
        elif command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self._arm(p1 == 1.0)
            result = mavlink.MAV_RESULT_ACCEPTED
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p1)
            if msg_id in self._intervals_s or msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                replies.append(self._build(msg_id, sim_time_s))
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_DENIED
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            replies.append(self._autopilot_version(sim_time_s))
            result = mavlink.MAV_RESULT_ACCEPTED
        elif command == mavlink.MAV_CMD_GET_HOME_POSITION:
            replies.append(self._home_position(sim_time_s))
            result = mavlink.MAV_RESULT_ACCEPTED
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(p1), p2, sim_time_s)
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        return [self._command_ack(peer, command, result)] + [
            Outgoing(peer.link, reply) for reply in replies
        ]

    def _set_interval(self, msg_id: int, interval_us: float, sim_time_s: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops a stream, 0 restores its default rate."""
        if msg_id not in self._intervals_s:
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0.0:
            self._intervals_s[msg_id] = None
        elif interval_us == 0.0:
            self._intervals_s[msg_id] = DEFAULT_INTERVALS_S[msg_id]
        else:
            self._intervals_s[msg_id] = interval_us / 1e6
        self._next_due_s[msg_id] = sim_time_s
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode_flags(self, base_mode: int, custom_mode: int, sim_time_s: float) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        try:
            mode = RoverMode(custom_mode)
        except ValueError:
            return mavlink.MAV_RESULT_FAILED
        if not self._set_mode(mode, sim_time_s):
            return mavlink.MAV_RESULT_FAILED
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, mode: RoverMode, sim_time_s: float) -> bool:
        """Enter ``mode``; False (and a STATUSTEXT) if it cannot be entered. Same mode: no-op."""
        if mode == self.mode:
            return True
        if mode == RoverMode.AUTO and len(self.server.items()) <= 1:
            self._statustext(mavlink.MAV_SEVERITY_NOTICE, "No Mission. Can't set AUTO.")
            return False
        self.mode = mode
        self._destination = None
        if mode in (RoverMode.LOITER, RoverMode.GUIDED):
            self._destination = self._station_here(sim_time_s)
        elif mode == RoverMode.AUTO:
            if self._complete or self._seq == 0:
                self._seq = 1
                self._complete = False
            self._start_item(sim_time_s)
            self._mission_current_now(sim_time_s)
        return True

    def _station_here(self, sim_time_s: float) -> _Destination:
        return _Destination(
            self._fix.east,
            self._fix.north,
            self.config.waypoint_radius_m,
            self.config.loiter_radius_m,
            reached_at_s=sim_time_s,
        )

    def _mission_start(self, first_seq: int, sim_time_s: float) -> int:
        count = len(self.server.items())
        if count <= 1:
            self._statustext(mavlink.MAV_SEVERITY_NOTICE, "No Mission. Can't set AUTO.")
            return mavlink.MAV_RESULT_FAILED
        if 1 <= first_seq < count:
            self._seq = first_seq
            self._complete = False
            if self.mode == RoverMode.AUTO:
                self._start_item(sim_time_s)
        return (
            mavlink.MAV_RESULT_ACCEPTED
            if self._set_mode(RoverMode.AUTO, sim_time_s)
            else mavlink.MAV_RESULT_FAILED
        )

    def _set_current(self, seq: int, sim_time_s: float) -> bool:
        """Make ``seq`` the current item (0 means the first after home); False if out of range."""
        count = len(self.server.items())
        if count <= 1 or not 0 <= seq < count:
            self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Mission item {seq} out of range")
            return False
        self._seq = max(seq, 1)
        self._complete = False
        if self.mode == RoverMode.AUTO:
            self._start_item(sim_time_s)
        self._mission_current_now(sim_time_s)
        return True

    def _arm(self, arm: bool) -> None:
        if arm and not self.armed:
            self._set_home()
        self.armed = arm

    def _set_home(self) -> None:
        """Home where the fix is (at start and on arming, as ArduPilot does)."""
        lat, lon = self._fix_geodetic()
        self.server.set_home(
            MissionItem(
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                x=deg_to_e7(lat),
                y=deg_to_e7(lon),
                z=self.datum.alt,
                frame=mavlink.MAV_FRAME_GLOBAL,
            )
        )

    def _clear_all(self, msg: Any, peer: Peer, link_time_s: float) -> list[Outgoing]:
        if self.mode == RoverMode.AUTO and not self._complete:
            # ArduPilot does not clear a mission it is running (an empty upload does).
            return [
                Outgoing(
                    peer.link,
                    mavlink.MAVLink_mission_ack_message(
                        peer.sysid, peer.compid, mavlink.MAV_MISSION_ERROR, msg.mission_type
                    ),
                )
            ]
        return self.server.handle(msg, peer, link_time_s)

    def _guided_target(self, msg: Any) -> None:
        if (
            self.mode != RoverMode.GUIDED
            or msg.coordinate_frame not in _TARGET_FRAMES
            or msg.type_mask & _POSITION_IGNORED
        ):
            return
        east, north = geodetic2enu(msg.lat_int / 1e7, msg.lon_int / 1e7, self.datum)
        self._destination = _Destination(
            float(east), float(north), self.config.waypoint_radius_m, self.config.loiter_radius_m
        )

    # -- mission --------------------------------------------------------------------------------

    def _mission_changed(self, sim_time_s: float) -> None:
        """A new mission arrived: restart the item being driven to, or start from scratch.

        Outside AUTO the next AUTO starts from the first item; in AUTO without items the boat stops.
        """
        if self.mode != RoverMode.AUTO:
            self._seq, self._complete = 0, False
        elif len(self.server.items()) <= 1:
            self._seq, self._complete, self._destination = 0, True, None
        elif self._destination is not None and self._destination.reached_at_s is None:
            self._start_item(sim_time_s)

    def _start_item(self, sim_time_s: float) -> None:
        """Head for the current item (or finish: the mission has no more items)."""
        items = self.server.items()
        if self._seq >= len(items):
            self._finish(len(items), sim_time_s)
        else:
            self._destination = self._load(items, self._seq)

    def _run_mission(self, sim_time_s: float) -> None:
        if self._complete:
            return
        if self._destination is None:
            self._start_item(sim_time_s)
        destination = self._destination
        if destination is None or not self._check_reached(destination, sim_time_s):
            return
        assert destination.reached_at_s is not None
        held = sim_time_s - destination.reached_at_s >= destination.hold_s
        if destination.command == mavlink.MAV_CMD_NAV_WAYPOINT and held:
            self._events.append(
                Outgoing(None, mavlink.MAVLink_mission_item_reached_message(self._seq))
            )
            self._seq += 1
            self._start_item(sim_time_s)
            if not self._complete:
                self._mission_current_now(sim_time_s)

    def _finish(self, count: int, sim_time_s: float) -> None:
        """Past the last item: the mission is complete and the boat stops (MIS_DONE_BEHAVE 0)."""
        self._complete = True
        self._destination = None
        self._seq = max(count - 1, 0)
        self._statustext(mavlink.MAV_SEVERITY_NOTICE, "Mission Complete")
        self._mission_current_now(sim_time_s)

    def _load(self, items: list[MissionItem], seq: int) -> _Destination:
        item = items[seq]
        east, north = geodetic2enu(item.lat, item.lon, self.datum)
        if item.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            radius = abs(item.param3) if item.param3 and not math.isnan(item.param3) else None
            return _Destination(
                float(east),
                float(north),
                self.config.waypoint_radius_m,
                radius or self.config.loiter_radius_m,
                seq=seq,
                command=item.command,
            )
        hold_s = max(item.param1, 0.0) if not math.isnan(item.param1) else 0.0
        acceptance = item.param2 if item.param2 > 0.0 else self.config.waypoint_radius_m
        return _Destination(
            float(east),
            float(north),
            acceptance,
            self.config.loiter_radius_m,
            seq=seq,
            command=item.command,
            fast=hold_s == 0.0 and seq + 1 < len(items),
            hold_s=hold_s,
        )

    def _check_reached(self, destination: _Destination, sim_time_s: float) -> bool:
        """True once the boat has been within the acceptance radius; says so the first time."""
        if destination.reached_at_s is not None:
            return True
        distance = math.hypot(
            destination.east - self._fix.east, destination.north - self._fix.north
        )
        if distance > destination.acceptance_m:
            return False
        destination.reached_at_s = sim_time_s
        if destination.seq is not None:
            self._statustext(mavlink.MAV_SEVERITY_INFO, f"Reached waypoint #{destination.seq}")
        return True


def _time_boot_ms(sim_time_s: float) -> int:
    """MAVLink time_boot_ms (uint32, wraps) for a sim time in seconds."""
    return round(sim_time_s * 1000.0) & 0xFFFFFFFF
