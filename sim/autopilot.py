"""A simulated ArduPilot Rover boat's autopilot, as a pure object over the vessel model.

:class:`RoverAutopilot` speaks MAVLink like an ArduPilot Rover boat, and says what the hull should
do (:class:`Guidance`). It takes messages and times and returns messages; it owns no socket and no
clock. :meth:`~RoverAutopilot.handle` answers one incoming message; :meth:`~RoverAutopilot.update`
runs once per simulator tick with the vessel's GPS fix: mission progress, then the telemetry that
is due. Sim time drives the vehicle (time_boot_ms, hold times, telemetry rates); link time drives
the mission protocol's timeouts, since those are about the link and not about the simulated world.

What it does, as ArduPilot Rover 4.5 does for a boat (FRAME_CLASS = boat):
- HEARTBEAT (MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA, Rover custom modes: MANUAL 0,
  HOLD 4, LOITER 5, AUTO 10, GUIDED 15; base_mode with CUSTOM_MODE_ENABLED and SAFETY_ARMED),
  SYS_STATUS, GLOBAL_POSITION_INT and MISSION_CURRENT streamed; SET_MESSAGE_INTERVAL changes rates.
- COMMAND_LONG and COMMAND_INT: DO_SET_MODE, MISSION_START (first/last item 0 only: anything
  else is DENIED; it switches to AUTO, and so does nothing in AUTO), DO_SET_MISSION_CURRENT
  (param2 = 1: the DO_JUMP counters reset, and a stopped or completed mission in AUTO resumes
  from the item), DO_CHANGE_SPEED, COMPONENT_ARM_DISARM, REQUEST_MESSAGE (AUTOPILOT_VERSION,
  HOME_POSITION and the streamed messages), REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION,
  SET_MESSAGE_INTERVAL, each answered by COMMAND_ACK; any other command: MAV_RESULT_UNSUPPORTED.
  SET_MODE; MISSION_SET_CURRENT (no ACK: MISSION_CURRENT echoes the seq asked for, as
  GCS_MAVLINK::handle_mission_set_current does, whatever item then runs).
- MISSION_CURRENT as GCS_MAVLINK::send_mission_current: seq the navigation command running (0
  before any), total the items after home (0 with home alone), mission_state NO_MISSION (home
  alone), NOT_STARTED (stopped: also outside AUTO, never PAUSED), ACTIVE or COMPLETE, and
  mission_mode 1 in AUTO, else 0.
- The mission protocol (sim.mission_server); home is mission item 0 and is reset on arming.
  MISSION_CLEAR_ALL is refused (MAV_MISSION_ERROR) while the mission runs.
- Modes: MANUAL and HOLD do not drive (a boat drifts); LOITER keeps station where the boat stops;
  GUIDED (below); AUTO runs the mission and cannot be entered without one ("No Mission. Can't set
  AUTO."). Entering AUTO keeps station at the stopping point (ModeAuto::_enter for a boat: the
  Loiter submode) and resumes the mission where it was (MIS_RESTART = 0); leaving it stops the
  mission; disarming outside AUTO resets it to its start. Every mode change resets the speed to
  WP_SPEED (wp_nav.init() on entering AUTO and GUIDED; the other modes do not drive by it).
- DO_CHANGE_SPEED (a command, or a mission item) as Rover's set_desired_speed in the mode and
  submode it comes in: driving to a point (AUTO and GUIDED), stopped or circling in AUTO, it sets
  the speed driven at from then on (refused below 0.05 m/s, AR_WPNav); keeping station (in AUTO
  or GUIDED: ModeLoiter's speed, which its controller overwrites) and in MANUAL, HOLD or LOITER
  it is taken (ACCEPTED, any speed >= 0) with no effect, so the next leg is driven at the speed
  set before; FAILED on a GUIDED velocity, yaw or rate setpoint (their speed is the message's),
  for a negative speed, and in GUIDED's stop. A mission item's change also says "speed: X m/s"
  whenever it was taken, as ModeAuto::do_change_speed does.
- GUIDED, as Rover's ModeGuided: entered keeping station at the stopping point. It takes
  SET_POSITION_TARGET_GLOBAL_INT (nothing outside GUIDED, and nothing in another frame than
  GLOBAL, GLOBAL_INT, GLOBAL_RELATIVE_ALT(_INT) or GLOBAL_TERRAIN_ALT(_INT)). Its type_mask is
  read as Rover reads it: the position counts as given unless any of X, Y, Z is marked ignored,
  the velocity unless any of VX, VY, VZ is, and a message with none of AX, AY, AZ marked ignored
  is dropped with only the STATUSTEXT "Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_IGNORE in
  mask" (no ACK: setpoints have none). A position (a valid latitude and longitude) is driven to
  and velocity and yaw are then ignored; it never times out: on reaching it the boat sends one
  MISSION_ITEM_REACHED with seq 0 and keeps station there. Without a position, a velocity
  (speed up to WP_SPEED, its direction or the yaw given as heading; astern when vx < 0 with a
  yaw or yaw rate), a yaw alone, or a yaw rate (with or without a velocity) is held for 3 s: with
  no new one by then the boat says "target not received last 3secs, stopping" and keeps station.
- POSITION_TARGET_GLOBAL_INT (1 Hz) reports the point the boat drives to or keeps station at
  (frame GLOBAL, only the position not ignored), in GUIDED, LOITER and AUTO; nothing without one.
- Station keeping, as Rover's Loiter: the boat holds the point where it stopped (its stopping
  point when the hold began), drifts freely inside LOIT_RADIUS and drives back from outside (at
  most at WP_SPEED, whatever speed was set).
- AUTO (sim.rover_mission sequences the items, as AP_Mission does; DO_JUMP loops with their
  repeat counts): NAV_WAYPOINT (param1 hold time s; reached within WP_RADIUS, param2 ignored as
  Rover ignores it; with a hold or as the last waypoint the boat stops and keeps station),
  NAV_LOITER_UNLIM (drives there, says "Reached waypoint", keeps station for ever: never
  complete, no MISSION_ITEM_REACHED; param3 ignored, LOIT_RADIUS governs), NAV_LOITER_TIME
  (param1 s of station keeping there), NAV_LOITER_TURNS (param1 turns of a circle of param3 m,
  CIRC_RADIUS when 0, counter-clockwise when negative), NAV_RETURN_TO_LAUNCH (to home),
  NAV_DELAY (param1 s of station keeping where the boat is), CONDITION_DELAY (param1 s) and
  CONDITION_DISTANCE (param1 m to the destination) before the do commands after them,
  DO_CHANGE_SPEED (param2 m/s, until the next mode change; see above: one run while the boat
  keeps station, as before the first waypoint on entering AUTO, does not set the speed),
  DO_SET_HOME (param1 = 1: here, else the item's position), DO_SET_REVERSE (param1 = 1: astern).
  A navigation command at latitude and longitude 0 is at the boat's position when it starts
  (Location::sanitize): a waypoint there is reached at once.
  Servo, relay, camera and gripper commands are accepted without effect; any other command is
  skipped ("Skipping invalid cmd #N" for a do command). MISSION_ITEM_REACHED when a command the
  boat verifies is done. After the last item the boat stops (MIS_DONE_BEHAVE = HOLD).
- A mission uploaded in AUTO is written in place, item by item as it arrives (sim.mission_server);
  each time the boat is driving to its item (not keeping station) and that item or the next
  changed, the item now at the current index is started again (Rover's mission change
  detection): it does not go back to item 1, and an upload cut off midway leaves it running what
  was written. A planner restarts the mission with DO_SET_MISSION_CURRENT.
- A disarmed boat runs its logic but does not drive.

References
----------
docs/design.md, "MAVLink behaviour" and "Known pitfalls"; ArduPilot Rover documentation (flight
modes, LOIT_RADIUS, WP_RADIUS, WP_SPEED, CIRC_RADIUS, MIS_DONE_BEHAVE, MIS_RESTART) and
Rover/mode_auto.cpp, Rover/mode_guided.cpp, Rover/mode_loiter.cpp, Rover/mode.cpp,
GCS_MAVLink_Rover.cpp, GCS_MAVLink/GCS_Common.cpp (behaviour, not code);
mavlink.io, "Mission Protocol", "Command Protocol", "Message Interval Protocol".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from enum import Enum
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.geo import Datum, enu2geodetic, geodetic2enu
from protocol.missions import MissionItem, deg_to_e7, is_nav_command
from protocol.vocabulary import RoverMode
from sim.mission_server import MissionServer, Outgoing, Peer
from sim.rover_mission import MissionSequencer, MissionState
from sim.vessel import GuidanceKind

__all__ = [
    "DEFAULT_INTERVALS_S",
    "AutopilotConfig",
    "Fix",
    "Guidance",
    "RoverAutopilot",
]


DEFAULT_INTERVALS_S: dict[int, float | None] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: 1.0,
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
# Rover reads each group of type_mask bits as "ignored" when any bit of the group is set.
_POSITION_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_VELOCITY_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
_ACCELERATION_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
_REPORTED_TARGET_MASK = (
    _VELOCITY_IGNORED
    | _ACCELERATION_IGNORED
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    | 0xF000
)
"""POSITION_TARGET_GLOBAL_INT's type_mask as Rover sends it: everything but the position."""
SETPOINT_TIMEOUT_S = 3.0
"""A velocity, yaw or turn-rate setpoint in GUIDED lapses this long after the last one."""
_AHEAD_M = 1000.0  # a heading setpoint steers at a point this far ahead of the boat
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
_MIN_SPEED = 0.05  # m/s: a smaller DO_CHANGE_SPEED is refused (AR_WPNav)
_COMMANDS_READING_P1_P2 = frozenset(
    {
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        mavlink.MAV_CMD_MISSION_START,
        mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_REQUEST_MESSAGE,
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
    }
)
"""The commands whose param1 and param2 the vessel reads (as integers, most of them)."""
_ALWAYS_DONE = frozenset(
    {
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        mavlink.MAV_CMD_DO_SET_HOME,
        mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        mavlink.MAV_CMD_DO_SET_ROI,
        mavlink.MAV_CMD_DO_SET_REVERSE,
        mavlink.MAV_CMD_DO_FENCE_ENABLE,
        mavlink.MAV_CMD_DO_GUIDED_LIMITS,
    }
)
"""Do commands Rover completes as soon as they are verified."""


@dataclass(frozen=True)
class AutopilotConfig:
    """One boat's MAVLink ids and the autopilot parameters it uses.

    ``cruise_speed`` m/s (WP_SPEED), ``loiter_radius_m`` (LOIT_RADIUS), ``waypoint_radius_m``
    (WP_RADIUS), ``circle_radius_m`` (CIRC_RADIUS), ``max_accel`` m/s^2 (the deceleration its
    stopping point assumes), ``mission_capacity`` items per mission store.
    """

    sysid: int
    compid: int = 1
    cruise_speed: float = 2.0
    loiter_radius_m: float = 2.0
    waypoint_radius_m: float = 2.0
    circle_radius_m: float = 20.0
    max_accel: float = 0.5
    mission_capacity: int = 500


class Fix(NamedTuple):
    """What the autopilot knows of its boat: GPS position (ENU m, and WGS84 degrees when the
    caller has converted it: None otherwise), velocity over ground (m/s), heading (degrees
    clockwise from north). A named tuple: the world makes one per vessel per tick, at a third of
    a frozen dataclass's cost."""

    east: float
    north: float
    lat: float | None
    lon: float | None
    ve: float
    vn: float
    heading_deg: float


class Guidance(NamedTuple):
    """What the autopilot asks of the hull: a GuidanceKind, a point (ENU m), a radius (m), the
    speed to drive at (m/s) and whether to drive astern. A named tuple, asked of every vessel
    every tick: the world reads the fleet's as the rows of one array."""

    kind: GuidanceKind
    east: float = 0.0
    north: float = 0.0
    radius_m: float = 0.0
    speed: float = 0.0
    reverse: bool = False


class _Submode(Enum):
    """What the boat is doing (Rover's ModeAuto submodes, and the same outside AUTO)."""

    STOP = "stop"
    WP = "wp"  # driving to a point
    LOITER = "loiter"  # keeping station at a point
    CIRCLE = "circle"
    HEADING = "heading"  # GUIDED: a heading (or a turn rate) and a speed, for 3 s


@dataclass
class _Drive:
    """The boat's present task: a submode and its point (ENU m).

    WP: ``fast`` drives through the point without slowing (a waypoint with a successor), and
    ``origin`` is where the leg began (a point passed counts as reached). ``target_e7`` is the
    point as (lat, lon) x 1e7 (a GUIDED position target's as it came), once it is known. CIRCLE:
    the point is the centre, ``radius_m`` and ``ccw`` the circle, ``turned_rad`` the angle gone
    round so far. HEADING: ``heading_deg`` (clockwise from north) at ``speed`` m/s (negative:
    astern), turning at ``turn_rate_deg_s`` when given; ``set_at_s`` when it came.
    """

    submode: _Submode
    east: float = 0.0
    north: float = 0.0
    fast: bool = False
    origin: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0
    ccw: bool = False
    turned_rad: float = 0.0
    last_angle_rad: float | None = None
    target_e7: tuple[int, int] | None = None
    heading_deg: float = 0.0
    speed: float = 0.0
    turn_rate_deg_s: float | None = None
    set_at_s: float = 0.0


@dataclass
class _NavCommand:
    """ModeAuto's record of the navigation command running: when its point was reached, how long
    to keep station there, and the extra state of delays and circles."""

    index: int
    command: int
    hold_s: float = 0.0
    reached_at_s: float | None = None
    delay_until_s: float | None = None
    turns: float = 0.0


@dataclass
class _Condition:
    """A CONDITION_DELAY (until ``until_s``) or CONDITION_DISTANCE (within ``distance_m``)."""

    until_s: float | None = None
    distance_m: float | None = None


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
        self.mission = MissionSequencer(
            self.server.items, self._start_command, self._verify_command, self._mission_complete
        )
        self._fix = fix
        self._now_s = 0.0
        self._drive = _Drive(_Submode.STOP)
        self._speed = config.cruise_speed
        self._reversed = False
        self._nav: _NavCommand | None = None
        self._condition: _Condition | None = None
        self._reported_seq = 0
        self._guided_notify = False  # one MISSION_ITEM_REACHED(0) due on reaching the target
        self._intervals_s = dict(DEFAULT_INTERVALS_S)
        self._next_due_s = dict.fromkeys(self._intervals_s, 0.0)
        self._telemetry_due_s = 0.0  # the earliest of the streams' next times
        self._events: list[Outgoing] = []
        self._builders: dict[int, Callable[[float], Any]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: self._position_target,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        self._set_home()
        self._mission_revision = self.server.revision
        self._mission_items = self.server.items()

    def position_due(self, sim_time_s: float) -> bool:
        """True if :meth:`update` at ``sim_time_s`` will report the position (it needs WGS84)."""
        interval = self._intervals_s[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        due = self._next_due_s[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        return interval is not None and sim_time_s >= due

    @property
    def mission_seq(self) -> int:
        """The current mission item, as MISSION_CURRENT reports it (0: none started)."""
        index = self.mission.nav_index
        return 0 if index is None else index

    @property
    def guidance(self) -> Guidance:
        """What the hull should do now."""
        drive = self._drive
        if not self.armed or drive.submode == _Submode.STOP:
            return Guidance(GuidanceKind.STOP)
        if drive.submode == _Submode.LOITER:
            return Guidance(
                GuidanceKind.LOITER,
                drive.east,
                drive.north,
                self.config.loiter_radius_m,
                self.config.cruise_speed,  # ModeLoiter drives back at most at WP_SPEED
                self._reversed,
            )
        if drive.submode == _Submode.CIRCLE:
            east, north = self._circle_carrot(drive)
            return Guidance(GuidanceKind.GOTO, east, north, 0.0, self._speed, self._reversed)
        if drive.submode == _Submode.HEADING:
            # Rover steers to the heading: here, at a point far ahead along it from the fix.
            heading = math.radians(drive.heading_deg)
            ahead = -_AHEAD_M if drive.speed < 0.0 else _AHEAD_M
            return Guidance(
                GuidanceKind.GOTO,
                self._fix.east + ahead * math.sin(heading),
                self._fix.north + ahead * math.cos(heading),
                0.0,
                abs(drive.speed),
                drive.speed < 0.0,
            )
        kind = GuidanceKind.GOTO if drive.fast else GuidanceKind.GOTO_STOP
        return Guidance(kind, drive.east, drive.north, 0.0, self._speed, self._reversed)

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
        self._now_s = sim_time_s
        peer = Peer(link, msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        out: list[Outgoing] = []
        if kind in _MISSION_MESSAGES:
            self.server.current_seq = self.mission_seq
            out = self.server.handle(msg, peer, link_time_s)
        elif kind == "MISSION_CLEAR_ALL":
            out = self._clear_all(msg, peer, link_time_s)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            out = self._command(msg, peer, sim_time_s)
        elif kind == "SET_MODE":
            result = self._set_mode_flags(msg.base_mode, msg.custom_mode)
            out = [self._command_ack(peer, mavlink.MAVLINK_MSG_ID_SET_MODE, result)]
        elif kind == "MISSION_SET_CURRENT":
            if self.mission.set_current(msg.seq):
                self._mission_current_now(echo_seq=msg.seq)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            self._guided_target(msg, sim_time_s)
        if self.server.revision != self._mission_revision:
            self._mission_revision = self.server.revision
            self._mission_changed()
        self._report_progress()
        return out + self._drain_events()

    def protocol_wakeup_s(self) -> float:
        """The link time at which a mission-protocol timer runs out (inf: none runs)."""
        return self.server.next_wakeup_s()

    def poll_protocol(self, link_time_s: float) -> list[Outgoing]:
        """What the mission protocol's timers send at ``link_time_s``, between ticks."""
        return self.server.poll(link_time_s)

    def update(
        self, fix: Fix, sim_time_s: float, link_time_s: float, *, heard: bool = True
    ) -> list[Outgoing]:
        """One tick with the latest GPS fix: mission progress, protocol timeouts, telemetry due
        (kept to its schedule but not built while nobody hears the vessel: ``heard`` False)."""
        elapsed_s = sim_time_s - self._now_s
        self._fix = fix
        self._now_s = sim_time_s
        self._progress_setpoint(elapsed_s)
        self._progress_drive()
        if self.mode == RoverMode.AUTO:
            self.mission.update()
        self._report_progress()
        out = self.server.poll(link_time_s)
        if sim_time_s < self._telemetry_due_s:  # most ticks (4 Hz, streams at 1 and 2 Hz)
            return self._drain_events() + out
        earliest_s = math.inf
        for msg_id, interval in self._intervals_s.items():
            if interval is None:
                continue
            due = self._next_due_s[msg_id]
            if sim_time_s >= due:
                due += interval
                if due <= sim_time_s:
                    due = sim_time_s + interval
                self._next_due_s[msg_id] = due
                if heard:
                    message = self._build(msg_id, sim_time_s)
                    if message is not None:
                        out.append(Outgoing(None, message))
            earliest_s = min(earliest_s, due)
        self._telemetry_due_s = earliest_s
        return self._drain_events() + out

    def _earliest_due_s(self) -> float:
        """The sim time of the next streamed message (inf: none streams)."""
        return min(
            (
                self._next_due_s[msg_id]
                for msg_id, interval in self._intervals_s.items()
                if interval is not None
            ),
            default=math.inf,
        )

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
        # The 13 fields every pymavlink has; the three *_extended ones (in 2.4.50, not in 2.4.41)
        # stay at their 0, which MAVLink 2 trims from the wire anyway: the same bytes.
        return mavlink.MAVLink_sys_status_message(
            SENSORS, SENSORS, SENSORS, 0, 12600, -1, 100, 0, 0, 0, 0, 0, 0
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

    def _mission_current(self, _sim_time_s: float, seq: int | None = None) -> Any:
        """MISSION_CURRENT naming ``seq`` (default: the navigation command running)."""
        count = len(self.server.items())
        state = self.mission.state
        if count <= 1:
            mission_state = mavlink.MISSION_STATE_NO_MISSION
        elif state == MissionState.COMPLETE:
            mission_state = mavlink.MISSION_STATE_COMPLETE
        elif state == MissionState.RUNNING:
            mission_state = mavlink.MISSION_STATE_ACTIVE
        else:  # AP_Mission's MISSION_STOPPED, before the first start and outside AUTO
            mission_state = mavlink.MISSION_STATE_NOT_STARTED
        return mavlink.MAVLink_mission_current_message(
            self.mission_seq if seq is None else seq,
            max(count - 1, 0),  # home not counted
            mission_state,
            1 if self.mode == RoverMode.AUTO else 0,  # current_mode_requires_mission()
        )

    def _position_target(self, sim_time_s: float) -> Any:
        """The point the boat drives to or keeps station at (None: it has none)."""
        drive = self._drive
        if drive.submode not in (_Submode.WP, _Submode.LOITER, _Submode.CIRCLE):
            return None
        if drive.target_e7 is None:  # once per point: the conversion is the costly part
            lat, lon = enu2geodetic(drive.east, drive.north, self.datum)
            drive.target_e7 = (deg_to_e7(float(lat)), deg_to_e7(float(lon)))
        lat_e7, lon_e7 = drive.target_e7
        return mavlink.MAVLink_position_target_global_int_message(
            _time_boot_ms(sim_time_s),
            mavlink.MAV_FRAME_GLOBAL,
            _REPORTED_TARGET_MASK,
            lat_e7,
            lon_e7,
            self.datum.alt,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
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

    def _mission_current_now(self, *, echo_seq: int | None = None) -> None:
        """Volunteer MISSION_CURRENT now: the item running, or ``echo_seq`` (MISSION_SET_CURRENT's
        answer; a change of the item running is volunteered after it)."""
        self._reported_seq = self.mission_seq if echo_seq is None else echo_seq
        self._events.append(Outgoing(None, self._mission_current(self._now_s, echo_seq)))

    def _report_progress(self) -> None:
        """Volunteer MISSION_CURRENT when the current item changed."""
        if self.mission_seq != self._reported_seq:
            self._mission_current_now()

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
        if command in _COMMANDS_READING_P1_P2 and not (math.isfinite(p1) and math.isfinite(p2)):
            # No mode, message, rate or item is NaN or infinite (and int() of one raised, which
            # ended the simulation of the whole fleet).
            return [self._command_ack(peer, command, mavlink.MAV_RESULT_DENIED)]
        replies: list[Any] = []
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            result = self._set_mode_flags(int(p1), int(p2))
        elif command == mavlink.MAV_CMD_DO_CHANGE_SPEED and p1 not in (
            mavlink.SPEED_TYPE_AIRSPEED,
            mavlink.SPEED_TYPE_GROUNDSPEED,
        ):
            result = mavlink.MAV_RESULT_DENIED  # a climb or descent speed
        elif command == mavlink.MAV_CMD_MISSION_START:
            result = self._mission_start(p1, p2)
        elif command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            result = self._do_set_mission_current(p1, p2)
        elif command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            result = (
                mavlink.MAV_RESULT_ACCEPTED if self._change_speed(p2) else mavlink.MAV_RESULT_FAILED
            )
        elif command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self._arm(p1 == 1.0)
            result = mavlink.MAV_RESULT_ACCEPTED
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p1)
            if msg_id in self._intervals_s or msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                reply = self._build(msg_id, sim_time_s)
                replies.extend([] if reply is None else [reply])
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
        self._telemetry_due_s = self._earliest_due_s()
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode_flags(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        try:
            mode = RoverMode(custom_mode)
        except ValueError:
            return mavlink.MAV_RESULT_FAILED
        if not self._set_mode(mode):
            return mavlink.MAV_RESULT_FAILED
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, mode: RoverMode) -> bool:
        """Enter ``mode``; False (and a STATUSTEXT) if it cannot be entered. Same mode: no-op."""
        if mode == self.mode:
            return True
        if mode == RoverMode.AUTO and len(self.server.items()) <= 1:
            self._statustext(mavlink.MAV_SEVERITY_NOTICE, "No Mission. Can't set AUTO.")
            return False
        if self.mode == RoverMode.AUTO:
            self.mission.stop()
        self.mode = mode
        self._speed = self.config.cruise_speed
        self._nav = None
        self._condition = None
        self._guided_notify = False
        if mode in (RoverMode.LOITER, RoverMode.GUIDED, RoverMode.AUTO):
            # A boat's ModeAuto and ModeGuided enter their Loiter submode: a DO_CHANGE_SPEED
            # before the mission's first waypoint then sets ModeLoiter's speed, not the leg's.
            self._keep_station()
        else:
            self._drive = _Drive(_Submode.STOP)
        if mode == RoverMode.AUTO:
            self.mission.resume()
            self._mission_current_now()
        return True

    def _mission_start(self, first: float, last: float) -> int:
        """MAV_CMD_MISSION_START: Rover takes no first/last item; it switches to AUTO."""
        if first != 0.0 or last != 0.0:  # NaN too
            return mavlink.MAV_RESULT_DENIED
        return (
            mavlink.MAV_RESULT_ACCEPTED
            if self._set_mode(RoverMode.AUTO)
            else (mavlink.MAV_RESULT_FAILED)
        )

    def _do_set_mission_current(self, seq: float, reset: float) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT; param2 = 1 (Rover 4.5+) also resets the DO_JUMP
        counters and resumes a stopped or completed mission in AUTO."""
        if not math.isfinite(seq) or seq < 0:
            return mavlink.MAV_RESULT_FAILED
        restart = int(reset) == 1
        if restart:
            self.mission.reset_jumps()
        if not self.mission.set_current(int(seq)):
            return mavlink.MAV_RESULT_FAILED
        if restart and self.mode == RoverMode.AUTO and self.mission.state == MissionState.STOPPED:
            self.mission.resume()
        self._mission_current_now()
        return mavlink.MAV_RESULT_ACCEPTED

    def _arm(self, arm: bool) -> None:
        if arm and not self.armed:
            self._set_home()
        if not arm and self.armed and self.mode != RoverMode.AUTO:
            self.mission.reset()  # AP_Arming_Rover::disarm: the next AUTO starts from item 1
        self.armed = arm

    def _set_home(self, lat_lon: tuple[float, float] | None = None) -> None:
        """Home at ``lat_lon`` (degrees), or where the fix is (at start and on arming)."""
        lat, lon = self._fix_geodetic() if lat_lon is None else lat_lon
        self.server.set_home(
            MissionItem(
                command=mavlink.MAV_CMD_NAV_WAYPOINT,
                x=deg_to_e7(lat),
                y=deg_to_e7(lon),
                z=self.datum.alt,
                frame=mavlink.MAV_FRAME_GLOBAL,
            )
        )

    def _home_en(self) -> tuple[float, float]:
        home = self.server.home
        assert home is not None  # set in __init__
        east, north = geodetic2enu(home.lat, home.lon, self.datum)
        return float(east), float(north)

    def _clear_all(self, msg: Any, peer: Peer, link_time_s: float) -> list[Outgoing]:
        if self.mission.state == MissionState.RUNNING:
            # AP_Mission::clear: not while the mission runs (an empty upload does clear it).
            return [
                Outgoing(
                    peer.link,
                    mavlink.MAVLink_mission_ack_message(
                        peer.sysid, peer.compid, mavlink.MAV_MISSION_ERROR, msg.mission_type
                    ),
                )
            ]
        return self.server.handle(msg, peer, link_time_s)

    def _guided_target(self, msg: Any, sim_time_s: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT as Rover's GCS_MAVLINK_Rover takes it (the module
        docstring says how); nothing answers it."""
        if self.mode != RoverMode.GUIDED or msg.coordinate_frame not in _TARGET_FRAMES:
            return
        mask = msg.type_mask
        use_position = not mask & _POSITION_IGNORED
        use_velocity = not mask & _VELOCITY_IGNORED
        use_yaw = not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        use_rate = not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
        if use_position and not (
            abs(msg.lat_int) <= 900_000_000 and abs(msg.lon_int) <= 1_800_000_000
        ):
            return
        speed = heading_deg = 0.0
        if use_velocity:
            speed = min(math.hypot(msg.vx, msg.vy), self.config.cruise_speed)
            heading_deg = math.degrees(math.atan2(msg.vy, msg.vx))  # NED: vx north, vy east
        if use_yaw:
            heading_deg = math.degrees(msg.yaw)
        if use_velocity and (use_yaw or use_rate) and msg.vx < 0.0:
            speed = -speed
        if not mask & _ACCELERATION_IGNORED:
            self._statustext(
                mavlink.MAV_SEVERITY_INFO,
                "Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_IGNORE in mask",
            )
            return
        if use_position:
            east, north = geodetic2enu(msg.lat_int / 1e7, msg.lon_int / 1e7, self.datum)
            self._drive_to(float(east), float(north), fast=False)
            self._drive.target_e7 = (msg.lat_int, msg.lon_int)
            self._guided_notify = True
        elif use_rate:
            if use_yaw:
                return  # a heading and a turn rate: Rover takes neither
            previous = self._drive
            self._drive = _Drive(
                _Submode.HEADING,
                heading_deg=previous.heading_deg
                if previous.submode == _Submode.HEADING
                else self._fix.heading_deg,
                speed=speed,
                turn_rate_deg_s=math.degrees(msg.yaw_rate),
                set_at_s=sim_time_s,
            )
        elif use_velocity or use_yaw:
            self._drive = _Drive(
                _Submode.HEADING, heading_deg=heading_deg, speed=speed, set_at_s=sim_time_s
            )

    def _progress_setpoint(self, elapsed_s: float) -> None:
        """Turn at a turn-rate setpoint; keep station once a heading setpoint has lapsed."""
        drive = self._drive
        if drive.submode != _Submode.HEADING:
            return
        if self._now_s - drive.set_at_s > SETPOINT_TIMEOUT_S:
            self._statustext(
                mavlink.MAV_SEVERITY_WARNING, "target not received last 3secs, stopping"
            )
            self._keep_station()
        elif drive.turn_rate_deg_s is not None:
            drive.heading_deg = (drive.heading_deg + drive.turn_rate_deg_s * elapsed_s) % 360.0

    def _change_speed(self, speed_m_s: float) -> bool:
        """DO_CHANGE_SPEED as the mode's and submode's set_desired_speed (Rover's mode.cpp,
        mode_auto.cpp, mode_guided.cpp): True if taken, whether or not it sets the speed the boat
        drives at (the module docstring says where it does)."""
        submode = self._drive.submode
        if not speed_m_s >= 0.0:  # NaN too
            return False
        if self.mode == RoverMode.GUIDED and submode in (_Submode.HEADING, _Submode.STOP):
            return False  # the setpoint's own speed; no speed control when stopped
        if self.mode not in (RoverMode.AUTO, RoverMode.GUIDED) or submode == _Submode.LOITER:
            return True  # Mode::set_desired_speed: ModeLoiter's, overwritten as it keeps station
        if speed_m_s < _MIN_SPEED:
            return False  # AR_WPNav::set_speed_max
        self._speed = float(speed_m_s)
        return True

    # -- driving --------------------------------------------------------------------------------

    def _drive_to(self, east: float, north: float, *, fast: bool) -> None:
        self._drive = _Drive(
            _Submode.WP, east, north, fast=fast, origin=(self._fix.east, self._fix.north)
        )

    def _keep_station(self) -> None:
        """Keep station at the stopping point: where the boat stops, braking at max_accel."""
        fix = self._fix
        speed = math.hypot(fix.ve, fix.vn)
        ahead_s = speed / (2.0 * self.config.max_accel)
        self._drive = _Drive(
            _Submode.LOITER, fix.east + fix.ve * ahead_s, fix.north + fix.vn * ahead_s
        )

    def _reached(self, drive: _Drive) -> bool:
        """Within WP_RADIUS of the point, or past it along the leg (AR_WPNav)."""
        fix = self._fix
        to_east, to_north = drive.east - fix.east, drive.north - fix.north
        if math.hypot(to_east, to_north) <= self.config.waypoint_radius_m:
            return True
        leg_east, leg_north = drive.east - drive.origin[0], drive.north - drive.origin[1]
        return leg_east * to_east + leg_north * to_north < 0.0

    def _progress_drive(self) -> None:
        """Reach points (and keep station there unless passing through), go round circles."""
        drive = self._drive
        if drive.submode == _Submode.CIRCLE:
            angle = math.atan2(self._fix.north - drive.north, self._fix.east - drive.east)
            if drive.last_angle_rad is not None:
                step = math.remainder(angle - drive.last_angle_rad, math.tau)
                drive.turned_rad += step if drive.ccw else -step
            drive.last_angle_rad = angle
            return
        if drive.submode != _Submode.WP or not self._reached(drive):
            return
        if self.mode == RoverMode.GUIDED and self._guided_notify:
            self._guided_notify = False
            self._events.append(Outgoing(None, mavlink.MAVLink_mission_item_reached_message(0)))
        nav = self._nav
        if self.mode == RoverMode.AUTO and nav is not None and nav.reached_at_s is None:
            nav.reached_at_s = self._now_s
            if nav.command != mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                held = f". Loiter for {nav.hold_s:.0f} seconds" if nav.hold_s > 0 else ""
                self._statustext(mavlink.MAV_SEVERITY_INFO, f"Reached waypoint #{nav.index}{held}")
        if not drive.fast:
            self._keep_station()

    def _circle_carrot(self, drive: _Drive) -> tuple[float, float]:
        """A point ahead of the boat on the circle, for it to chase round."""
        fix = self._fix
        angle = math.atan2(fix.north - drive.north, fix.east - drive.east)
        lead = min(math.pi / 4.0, 2.0 * self.config.waypoint_radius_m / drive.radius_m)
        ahead = angle + (lead if drive.ccw else -lead)
        return (
            drive.east + drive.radius_m * math.cos(ahead),
            drive.north + drive.radius_m * math.sin(ahead),
        )

    # -- the mission (ModeAuto's start and verify of each command) ------------------------------

    def _mission_changed(self) -> None:
        """A new mission was written: in AUTO, restart the item the boat is driving to if it
        changed (Rover's mission change detection); an emptied mission stops the boat."""
        before, self._mission_items = self._mission_items, self.server.items()
        if self.mode != RoverMode.AUTO:
            return
        if len(self._mission_items) <= 1:
            self.mission.abandon()
            self._nav = None
            self._drive = _Drive(_Submode.STOP)
            return
        index = self.mission.nav_index
        if (
            index is None
            or self.mission.state != MissionState.RUNNING
            or self._drive.submode != _Submode.WP
        ):
            return
        window = slice(index, index + 2)
        if before[window] != self._mission_items[window] and self.mission.restart_nav():
            self._statustext(
                mavlink.MAV_SEVERITY_CRITICAL, "Auto mission changed, restarted command"
            )

    def _item_en(self, item: MissionItem) -> tuple[float, float]:
        """The item's position (ENU m); latitude and longitude 0 is where the boat is now, as
        Rover's commands take it (Location::sanitize)."""
        if item.x == 0 and item.y == 0:
            return self._fix.east, self._fix.north
        east, north = geodetic2enu(item.lat, item.lon, self.datum)
        return float(east), float(north)

    def _start_command(self, index: int, item: MissionItem) -> bool:
        command = item.command
        if is_nav_command(command):
            return self._start_nav(index, item)
        if command == mavlink.MAV_CMD_CONDITION_DELAY:
            self._condition = _Condition(until_s=self._now_s + max(item.param1, 0.0))
        elif command == mavlink.MAV_CMD_CONDITION_DISTANCE:
            self._condition = _Condition(distance_m=item.param1)
        elif command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if self._change_speed(item.param2):
                self._statustext(mavlink.MAV_SEVERITY_INFO, f"speed: {item.param2:.1f} m/s")
        elif command == mavlink.MAV_CMD_DO_SET_HOME:
            self._set_home(None if item.param1 == 1.0 else (item.lat, item.lon))
        elif command == mavlink.MAV_CMD_DO_SET_REVERSE:
            self._reversed = item.param1 == 1.0
        else:
            return False
        return True

    def _start_nav(self, index: int, item: MissionItem) -> bool:
        command = item.command
        nav = _NavCommand(index, command)
        if command == mavlink.MAV_CMD_NAV_WAYPOINT:
            nav.hold_s = max(item.param1, 0.0)
            fast = nav.hold_s == 0.0 and self.mission.next_nav_index(index + 1) is not None
            self._drive_to(*self._item_en(item), fast=fast)
        elif command in (mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_LOITER_TIME):
            if command == mavlink.MAV_CMD_NAV_LOITER_TIME:
                nav.hold_s = max(item.param1, 0.0)
            self._drive_to(*self._item_en(item), fast=False)
        elif command == mavlink.MAV_CMD_NAV_LOITER_TURNS:
            nav.turns = max(item.param1, 0.0)
            radius = abs(item.param3) or self.config.circle_radius_m
            east, north = self._item_en(item)
            self._drive = _Drive(_Submode.CIRCLE, east, north, radius_m=radius, ccw=item.param3 < 0)
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._drive_to(*self._home_en(), fast=False)
        elif command == mavlink.MAV_CMD_NAV_DELAY:
            # A delay until a time of day (param1 < 0) needs a clock the simulator does not keep.
            nav.delay_until_s = self._now_s + max(item.param1, 0.0)
            self._keep_station()
            self._statustext(mavlink.MAV_SEVERITY_INFO, f"Delaying {max(item.param1, 0.0):.0f} sec")
        else:
            return False
        self._nav = nav
        return True

    def _verify_command(self, index: int, item: MissionItem) -> bool:
        done = self._verified(item.command)
        if done:
            self._events.append(Outgoing(None, mavlink.MAVLink_mission_item_reached_message(index)))
        return done

    def _verified(self, command: int) -> bool:
        nav = self._nav
        if command in (
            mavlink.MAV_CMD_NAV_WAYPOINT,
            mavlink.MAV_CMD_NAV_LOITER_TIME,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        ):
            if nav is None or nav.reached_at_s is None:
                return False
            if self._now_s - nav.reached_at_s < nav.hold_s:
                return False
            if command == mavlink.MAV_CMD_NAV_LOITER_TIME:
                self._statustext(mavlink.MAV_SEVERITY_WARNING, "Finished active loiter")
            return True
        if command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return False
        if command == mavlink.MAV_CMD_NAV_LOITER_TURNS:
            return self._drive.turned_rad >= math.tau * (0.0 if nav is None else nav.turns)
        if command == mavlink.MAV_CMD_NAV_DELAY:
            return nav is None or nav.delay_until_s is None or self._now_s > nav.delay_until_s
        if command in (mavlink.MAV_CMD_CONDITION_DELAY, mavlink.MAV_CMD_CONDITION_DISTANCE):
            return self._condition_met()
        if command in _ALWAYS_DONE:
            return True
        self._statustext(mavlink.MAV_SEVERITY_WARNING, f"Skipping invalid cmd #{command}")
        return True

    def _condition_met(self) -> bool:
        condition = self._condition
        if condition is None:
            return True
        if condition.until_s is not None:
            met = self._now_s > condition.until_s
        else:
            drive = self._drive
            distance = math.hypot(drive.east - self._fix.east, drive.north - self._fix.north)
            met = drive.submode != _Submode.WP or distance < (condition.distance_m or 0.0)
        if met:
            self._condition = None
        return met

    def _mission_complete(self) -> None:
        """Past the last item (MIS_DONE_BEHAVE = HOLD): the boat stops."""
        self._nav = None
        self._drive = _Drive(_Submode.STOP)
        self._statustext(mavlink.MAV_SEVERITY_NOTICE, "Mission Complete")
        self._mission_current_now()


def _time_boot_ms(sim_time_s: float) -> int:
    """MAVLink time_boot_ms (uint32, wraps) for a sim time in seconds."""
    return round(sim_time_s * 1000.0) & 0xFFFFFFFF
