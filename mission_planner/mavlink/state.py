"""What the planner knows about a vessel from its telemetry: a frozen VesselTelemetry, and one pure
function that folds a message into it.

Heartbeat tracking: a vessel is UNKNOWN until its first HEARTBEAT, ONLINE while its last one is
younger than HEARTBEAT_STALE_AFTER_S, STALE until HEARTBEAT_LOST_AFTER_S, then LOST.
Times are seconds on the caller's clock (the client's, time.monotonic() in production).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.vocabulary import LinkState, RoverMode

__all__ = [
    "HEARTBEAT_LOST_AFTER_S",
    "HEARTBEAT_STALE_AFTER_S",
    "VesselTelemetry",
    "apply_message",
]

HEARTBEAT_STALE_AFTER_S = 3.0  # three missed beats at MAVLink's 1 Hz
HEARTBEAT_LOST_AFTER_S = 10.0
_HEADING_UNKNOWN = 0xFFFF
REBOOT_DROP_MS = 1000
"""A time_boot_ms this much below the last one heard is a reboot (a late UDP datagram is older by
a few hundred milliseconds at most)."""


@dataclass(frozen=True)
class VesselTelemetry:
    """The latest telemetry of one vessel (one system id, its autopilot component).

    Positions are WGS84 degrees x 1e7 as in GLOBAL_POSITION_INT; velocities in m/s; ``*_at_s``
    when the message that set them was read. None: not heard yet. ``target_*`` is the point the
    vessel says it drives to or keeps station at (POSITION_TARGET_GLOBAL_INT). ``boots`` counts
    the reboots heard: GLOBAL_POSITION_INT's time_boot_ms going back (:data:`REBOOT_DROP_MS`).
    """

    system_id: int
    component_id: int
    heartbeat_at_s: float | None = None
    vehicle_type: int | None = None
    autopilot: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int | None = None
    position_at_s: float | None = None
    lat_e7: int | None = None
    lon_e7: int | None = None
    relative_alt_m: float | None = None
    velocity_north_m_s: float | None = None
    velocity_east_m_s: float | None = None
    heading_deg: float | None = None
    mission_current_seq: int | None = None
    mission_total: int | None = None
    last_reached_seq: int | None = None
    reached_at_s: float | None = None
    target_at_s: float | None = None
    target_lat_e7: int | None = None
    target_lon_e7: int | None = None
    time_boot_ms: int | None = None
    boots: int = 0

    def link_status(self, now_s: float) -> LinkState:
        """ONLINE, STALE or LOST by the age of the last HEARTBEAT at ``now_s``; UNKNOWN before."""
        if self.heartbeat_at_s is None:
            return LinkState.UNKNOWN
        age_s = now_s - self.heartbeat_at_s
        if age_s < HEARTBEAT_STALE_AFTER_S:
            return LinkState.ONLINE
        if age_s < HEARTBEAT_LOST_AFTER_S:
            return LinkState.STALE
        return LinkState.LOST

    @property
    def is_ardupilot(self) -> bool:
        """True if the HEARTBEAT names ArduPilot (item 0 is home; Rover custom modes apply)."""
        return self.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def armed(self) -> bool:
        """True if the HEARTBEAT's base_mode has MAV_MODE_FLAG_SAFETY_ARMED."""
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def rover_mode(self) -> RoverMode | None:
        """The ArduPilot Rover mode, if the vessel is ArduPilot and in one the planner knows."""
        if not (self.is_ardupilot and self.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return None
        try:
            return RoverMode(self.custom_mode)
        except ValueError:
            return None


def apply_message(
    state: VesselTelemetry, msg: mavlink.MAVLink_message, now_s: float
) -> VesselTelemetry:
    """``state`` updated by ``msg`` read at ``now_s``; messages of other components are ignored."""
    if msg.get_srcSystem() != state.system_id or msg.get_srcComponent() != state.component_id:
        return state
    kind = msg.get_type()
    if kind == "HEARTBEAT":
        return replace(
            state,
            heartbeat_at_s=now_s,
            vehicle_type=msg.type,
            autopilot=msg.autopilot,
            base_mode=msg.base_mode,
            custom_mode=msg.custom_mode,
            system_status=msg.system_status,
        )
    if kind == "GLOBAL_POSITION_INT":
        rebooted = (
            state.time_boot_ms is not None
            and msg.time_boot_ms + REBOOT_DROP_MS < state.time_boot_ms
        )
        return replace(
            state,
            time_boot_ms=msg.time_boot_ms,
            boots=state.boots + rebooted,
            position_at_s=now_s,
            lat_e7=msg.lat,
            lon_e7=msg.lon,
            relative_alt_m=msg.relative_alt / 1000.0,
            velocity_north_m_s=msg.vx / 100.0,
            velocity_east_m_s=msg.vy / 100.0,
            heading_deg=None if msg.hdg == _HEADING_UNKNOWN else msg.hdg / 100.0,
        )
    if kind == "MISSION_CURRENT":
        return replace(state, mission_current_seq=msg.seq, mission_total=msg.total)
    if kind == "MISSION_ITEM_REACHED":
        return replace(state, last_reached_seq=msg.seq, reached_at_s=now_s)
    if kind == "POSITION_TARGET_GLOBAL_INT":
        return replace(
            state, target_at_s=now_s, target_lat_e7=msg.lat_int, target_lon_e7=msg.lon_int
        )
    return state
