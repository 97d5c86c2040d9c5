"""Surface-vessel kinematics and guidance: plain functions over arrays of vessels.

A vessel is a point with a heading (degrees clockwise from north) and a speed through the water
(m/s; negative when it drives astern). Each step turns it towards a demanded heading at no more than its turn rate,
changes its speed towards a demanded speed at no more than its acceleration, and moves it by its
own velocity plus the water current. The guidance turns what an autopilot asks (stop, go to a
point, go to a point and stop there, keep station) into that demanded heading and speed, from the
position the autopilot believes (its GPS fix), the way ArduPilot Rover steers a boat.

All functions take arrays with one entry per vessel, return new arrays, and change nothing.

References
----------
ArduPilot Rover documentation: "Loiter Mode" (boats drift inside LOIT_RADIUS and drive back when
outside, at a speed proportional to the distance beyond it: LOIT_SPEED_GAIN), "Hold Mode" (a boat
stops driving and drifts), waypoint navigation (slows so as to stop at a final waypoint).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

__all__ = [
    "LOITER_SPEED_GAIN",
    "GuidanceKind",
    "VesselLimits",
    "VesselStates",
    "bearing_deg",
    "gps_fix",
    "ground_velocity",
    "steer",
    "step",
]

LOITER_SPEED_GAIN = 0.5
"""Station-keeping speed per metre beyond the loiter radius, 1/s (ArduPilot LOIT_SPEED_GAIN)."""


class GuidanceKind(IntEnum):
    """What the autopilot asks of the hull."""

    STOP = 0
    """No thrust: the vessel slows down and drifts with the current."""
    GOTO = 1
    """Drive to a point at cruise speed, without slowing for it (a waypoint with a successor)."""
    GOTO_STOP = 2
    """Drive to a point and slow down so as to stop there."""
    LOITER = 3
    """Keep station: drift inside the radius, drive back towards the point when outside."""


@dataclass(frozen=True)
class VesselLimits:
    """Per-vessel limits: speed (m/s), acceleration (m/s^2), turn rate (deg/s); arrays (n,)."""

    max_speed: np.ndarray
    max_accel: np.ndarray
    max_turn_rate: np.ndarray


@dataclass(frozen=True)
class VesselStates:
    """Per-vessel true state: ENU position (m), heading (deg from north), speed in water (m/s,
    negative astern)."""

    east: np.ndarray
    north: np.ndarray
    heading_deg: np.ndarray
    speed: np.ndarray


def _pairs(east: np.ndarray, north: np.ndarray) -> np.ndarray:
    """(n, 2) rows (east, north): np.stack's result, without its Python-level checks (a few us,
    several times a tick)."""
    pairs = np.empty((*np.shape(east), 2))
    pairs[..., 0] = east
    pairs[..., 1] = north
    return pairs


def _wrap_deg(angle_deg: np.ndarray) -> np.ndarray:
    """Angle in (-180, 180] degrees."""
    return 180.0 - np.mod(180.0 - angle_deg, 360.0)


def bearing_deg(
    from_east: np.ndarray, from_north: np.ndarray, to_east: np.ndarray, to_north: np.ndarray
) -> np.ndarray:
    """Bearing from one point to another, degrees clockwise from north in [0, 360)."""
    return np.mod(np.degrees(np.arctan2(to_east - from_east, to_north - from_north)), 360.0)


def ground_velocity(states: VesselStates, current_en: tuple[float, float]) -> np.ndarray:
    """Velocity over ground (east, north) in m/s, shape (n, 2): own velocity plus current."""
    heading = np.radians(states.heading_deg)
    return _pairs(
        states.speed * np.sin(heading) + current_en[0],
        states.speed * np.cos(heading) + current_en[1],
    )


def step(
    states: VesselStates,
    desired_heading_deg: np.ndarray,
    desired_speed: np.ndarray,
    limits: VesselLimits,
    current_en: tuple[float, float],
    dt_s: float,
) -> VesselStates:
    """Advance every vessel by ``dt_s`` seconds towards its demanded heading and speed.

    The heading changes by at most ``max_turn_rate * dt`` the short way round, the speed by at most
    ``max_accel * dt`` and stays in [-max_speed, max_speed]; the position moves by the new velocity plus the
    current (east, north, m/s) times ``dt`` (semi-implicit Euler).
    """
    # np.minimum/np.maximum rather than np.clip: this runs every tick on a few elements.
    max_turn = limits.max_turn_rate * dt_s
    turn = _wrap_deg(desired_heading_deg - states.heading_deg)
    heading = np.mod(states.heading_deg + np.minimum(np.maximum(turn, -max_turn), max_turn), 360.0)
    max_dv = limits.max_accel * dt_s
    target_speed = np.minimum(np.maximum(desired_speed, -limits.max_speed), limits.max_speed)
    change = np.minimum(np.maximum(target_speed - states.speed, -max_dv), max_dv)
    speed = states.speed + change
    radians = np.radians(heading)
    return VesselStates(
        east=states.east + (speed * np.sin(radians) + current_en[0]) * dt_s,
        north=states.north + (speed * np.cos(radians) + current_en[1]) * dt_s,
        heading_deg=heading,
        speed=speed,
    )


def steer(
    fix_east: np.ndarray,
    fix_north: np.ndarray,
    heading_deg: np.ndarray,
    kind: np.ndarray,
    target_east: np.ndarray,
    target_north: np.ndarray,
    radius_m: np.ndarray,
    cruise_speed: np.ndarray,
    max_accel: np.ndarray,
    reverse: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The demanded (heading in degrees, speed in m/s) of every vessel, from its GPS fix.

    ``kind`` holds GuidanceKind values. GOTO drives at cruise speed, GOTO_STOP at no more than
    sqrt(2 a d) so that it can stop at the point, LOITER at LOITER_SPEED_GAIN * (d - radius) when
    outside the radius and not at all inside it; STOP does not drive. The speed is scaled by the
    cosine of the heading error (nothing while facing away), so that the vessel turns before it
    drives. The heading of a vessel that does not drive is its present heading. Where
    ``reverse`` is set (ArduPilot's DO_SET_REVERSE) the vessel drives astern: its stern towards
    the point, the speed negative.
    """
    distance = np.hypot(target_east - fix_east, target_north - fix_north)
    bearing = bearing_deg(fix_east, fix_north, target_east, target_north)
    # Against the kinds' int values: an array compared with an IntEnum member costs 4 us more.
    # A kind (or astern) that no vessel has is skipped: this runs every tick, and a fleet's
    # vessels are mostly of one or two kinds (the same numbers: np.where of a mask with no True
    # is its other argument).
    speed = np.where(kind == GuidanceKind.GOTO.value, cruise_speed, 0.0)
    stopping = kind == GuidanceKind.GOTO_STOP.value
    if stopping.any():
        speed = np.where(
            stopping, np.minimum(cruise_speed, np.sqrt(2.0 * max_accel * distance)), speed
        )
    loitering = kind == GuidanceKind.LOITER.value
    if loitering.any():
        speed = np.where(
            loitering,
            np.minimum(LOITER_SPEED_GAIN * np.maximum(distance - radius_m, 0.0), cruise_speed),
            speed,
        )
    astern = np.zeros(np.shape(kind), dtype=bool) if reverse is None else np.asarray(reverse)
    any_astern = bool(astern.any())
    facing = np.where(astern, np.mod(bearing + 180.0, 360.0), bearing) if any_astern else bearing
    heading = np.where(speed > 0.0, facing, heading_deg)
    alignment = np.maximum(np.cos(np.radians(heading - heading_deg)), 0.0)
    if any_astern:
        return heading, np.where(astern, -1.0, 1.0) * speed * alignment
    return heading, speed * alignment  # 1.0 * speed is speed


def gps_fix(states: VesselStates, gps_std_m: float, normal_draws: np.ndarray) -> np.ndarray:
    """What the GPS reports: true (east, north) plus gps_std times standard normal draws (n, 2)."""
    return _pairs(states.east, states.north) + gps_std_m * normal_draws
