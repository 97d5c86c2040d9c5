"""AUV motion at known depth: static, constant velocity, or along waypoints at a speed.

The motion is a pure function of time: the position and velocity of every target at any ``t``
(seconds since the start), with no state to advance. A waypoint target starts at its (east, north),
goes through its waypoints in order at its speed, and stops at the last one.

References
----------
docs/design.md, "Scenario and config files" ([[targets]]: east, north, depth; ve, vn; waypoints and speed).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.scenario import Target

__all__ = ["TargetTracks", "WaypointPath", "positions", "tracks_from_scenario", "velocities"]


@dataclass(frozen=True)
class WaypointPath:
    """A polyline of points (k, 2) in ENU metres with its cumulative arc length (k,), and a speed."""

    points: np.ndarray
    arc_length_m: np.ndarray
    speed: float

    @classmethod
    def through(cls, points: np.ndarray, speed: float) -> WaypointPath:
        """The path through ``points`` in order, repeated points dropped."""
        points = np.asarray(points, dtype=float)
        keep = np.concatenate(([True], np.any(np.diff(points, axis=0) != 0.0, axis=1)))
        points = points[keep]
        segment = np.hypot(*np.diff(points, axis=0).T)
        return cls(points, np.concatenate(([0.0], np.cumsum(segment))), float(speed))


@dataclass(frozen=True)
class TargetTracks:
    """The motion of n targets: start (n, 2) and velocity (n, 2) in ENU, depth (n,), paths.

    ``paths[j]`` is None for a static or constant-velocity target, else its WaypointPath (whose
    first point is the start); such a target's ``velocity_en`` row is unused.
    """

    ids: tuple[str, ...]
    depth_m: np.ndarray
    start_en: np.ndarray
    velocity_en: np.ndarray
    paths: tuple[WaypointPath | None, ...]


def tracks_from_scenario(targets: Sequence[Target]) -> TargetTracks:
    """The scenario's [[targets]] as TargetTracks."""
    start = np.array([[t.east, t.north] for t in targets], dtype=float)
    paths = tuple(
        None
        if t.waypoints is None or t.speed is None
        else WaypointPath.through(np.vstack(([t.east, t.north], t.waypoints)), t.speed)
        for t in targets
    )
    return TargetTracks(
        ids=tuple(t.id for t in targets),
        depth_m=np.array([t.depth for t in targets], dtype=float),
        start_en=start,
        velocity_en=np.array([[t.ve, t.vn] for t in targets], dtype=float),
        paths=paths,
    )


def positions(tracks: TargetTracks, t_s: float | np.ndarray) -> np.ndarray:
    """Every target's (east, north) at time ``t_s``, metres, shape (n, 2).

    ``t_s`` is one time (s) for every target, or one time per target, shape (n,).
    """
    t = np.asarray(t_s, dtype=float)
    result = tracks.start_en + tracks.velocity_en * t[..., None]
    for index, path in enumerate(tracks.paths):
        if path is not None:
            travelled = path.speed * (t if t.ndim == 0 else t[index])
            result[index] = (
                np.interp(travelled, path.arc_length_m, path.points[:, 0]),
                np.interp(travelled, path.arc_length_m, path.points[:, 1]),
            )
    return result


def velocities(tracks: TargetTracks, t_s: float) -> np.ndarray:
    """Every target's (ve, vn) at time ``t_s``, m/s, shape (n, 2); zero once a path has ended."""
    result = tracks.velocity_en.copy()
    for index, path in enumerate(tracks.paths):
        if path is None:
            continue
        travelled = path.speed * t_s
        if travelled >= path.arc_length_m[-1]:
            result[index] = 0.0
            continue
        segment = np.searchsorted(path.arc_length_m, travelled, side="right") - 1
        direction = path.points[segment + 1] - path.points[segment]
        result[index] = path.speed * direction / np.hypot(*direction)
    return result
