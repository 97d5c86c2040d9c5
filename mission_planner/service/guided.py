"""Horizon mode's GUIDED execution: each vessel driven along its planned path the way ArduPilot
Rover takes it, on its own thread.

The pure part, :func:`setpoint`: where on its path a vessel should be now (the path's points
joined by straight legs, each at its constant speed, from the plan's time on), and what to stream
to it: a position :data:`LEAD_S` seconds of path ahead of that point (at least
:data:`MIN_LEAD_M`, and never less than that ahead of the boat itself), and the speed for
DO_CHANGE_SPEED: the leg's speed plus :data:`CATCH_UP_GAIN` per metre the boat is behind (less
when it is ahead), within its top speed. Past the path's end the point is the end: the boat
reaches it and keeps station there, which is also what it does when the planner falls silent
(Rover's position targets never time out).

:class:`GuidedWorker` carries that out over a :class:`GuidedPort`. For the first path it is
given, or a new one after the vessel left GUIDED, it arms the vessel (if so configured), switches
it to GUIDED, asks for POSITION_TARGET_GLOBAL_INT once a second, sends the first position target
and waits until the vessel reports it as its own. From then on it streams the moving point every
:data:`STREAM_INTERVAL_S` of the estimates' time base (sim seconds in a simulation) without
waiting, and checks the vessel's POSITION_TARGET_GLOBAL_INT against the points it sent.

The speed, DO_CHANGE_SPEED, goes right after a position target that the vessel drives to: one at
least :data:`ACTIVE_TARGET_M` from where the vessel was. Rover sets the speed it drives at only
then (ModeGuided's WP submode); keeping station (on entering GUIDED, at a target it reached: a
path at rest, its end) it answers ACCEPTED and keeps the speed for its station keeping, which
never uses it, so an ACCEPTED says nothing, and a speed is only counted as set when it went while
the vessel drove. Every entry into GUIDED resets Rover's speed to WP_SPEED (wp_nav.init()), so
after one, the worker's or someone else's, the speed is sent again; otherwise when it should
change by more than :data:`SPEED_STEP_M_S`. A refusal is logged and the speed sent again with the
next target. A vessel switched out of GUIDED (by its operator, its failsafe) is streamed nothing and
is not taken back by the plan of every period: only by a plan given with ``take_over`` (the
operator's replan, or the vessel joining the plan); one that rebooted (it comes back disarmed
in its initial mode) is engaged again as a new one. Failures are retried with backoff, as mission
uploads are (service/worker.py), and logged in the plan log. While the planner is paused no
vessel is put into GUIDED (one that follows its path goes on; one the operator's hold stopped
stays in HOLD until resume puts it back on its path).

References
----------
docs/design.md, "Known pitfalls" (Rover GUIDED); mission_planner/mavlink/guided.py.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mission_planner.service.health import ThreadHealth
from mission_planner.service.planlog import PlanLog
from mission_planner.service.vessels import VesselError, VesselPort, VesselSnapshot
from mission_planner.service.worker import VesselExecutor, WorkerState, WorkerStatus
from protocol.geo import Datum, enu2geodetic, geodetic2enu
from protocol.messages import VesselPath
from protocol.missions import deg_to_e7
from protocol.vocabulary import LinkState

__all__ = [
    "ACTIVE_TARGET_M",
    "CATCH_UP_GAIN",
    "LEAD_S",
    "MIN_LEAD_M",
    "MIN_SPEED_M_S",
    "SPEED_STEP_M_S",
    "STREAM_INTERVAL_S",
    "GuidedPort",
    "GuidedWorker",
    "Setpoint",
    "guided_state",
    "path_position",
    "setpoint",
]

log = logging.getLogger("auvloc.planner")

LEAD_S = 5.0
"""How far ahead of where the vessel should be the streamed point is, in seconds of path."""
MIN_LEAD_M = 10.0
"""The least lead, m: more than a boat at 2.5 m/s needs to stop (6 m at 0.5 m/s^2) plus its
WP_RADIUS, so that it drives on towards the point instead of reaching it and stopping."""
CATCH_UP_GAIN = 0.1
"""Speed added per metre behind the path's schedule, 1/s (10 m behind: 1 m/s faster)."""
SPEED_STEP_M_S = 0.1
"""The speed is changed when it should change by more than this, m/s."""
STREAM_INTERVAL_S = 1.0
"""Between two streamed position targets, seconds of the estimates' time base."""
MIN_SPEED_M_S = 0.2
"""The slowest speed asked for, m/s (Rover refuses a DO_CHANGE_SPEED near 0)."""
ACTIVE_TARGET_M = 0.5 * MIN_LEAD_M
"""A position target this far from where the vessel was is one it drives to when the speed that
follows it comes: beyond a boat's WP_RADIUS (2 m by default), and beyond what it covers in the
time a command takes to come. Streamed targets are MIN_LEAD_M ahead until the path's end."""
_POLL_S = 0.02  # how often the worker looks at the clock (wall seconds)
_FAULT_PAUSE_S = 1.0
_REPORTS_KEPT = 4  # sent points the vessel's 1 Hz POSITION_TARGET_GLOBAL_INT may still name


@dataclass(frozen=True)
class Setpoint:
    """What to stream to a vessel at one time: the point (ENU m) and the speed (m/s); where its
    path puts it now (``scheduled``, ENU m), and how far behind that it is along the path
    (``behind_m``; negative when ahead)."""

    east: float
    north: float
    speed: float
    scheduled: tuple[float, float]
    behind_m: float


def _arrays(path: VesselPath) -> tuple[np.ndarray, np.ndarray]:
    times = np.array([point.t for point in path.points])
    points = np.array([[point.east, point.north] for point in path.points])
    return times, points


def path_position(path: VesselPath, t_s: float) -> tuple[float, float]:
    """Where ``path`` puts its vessel ``t_s`` seconds after the plan's time (ENU m): on the
    straight leg between two points at that leg's speed; its first point before it starts, its
    last after it ends."""
    times, points = _arrays(path)
    return float(np.interp(t_s, times, points[:, 0])), float(np.interp(t_s, times, points[:, 1]))


def _along(points: np.ndarray, arcs: np.ndarray, s_m: float) -> np.ndarray:
    """The point ``s_m`` metres along the polyline (its ends beyond them)."""
    return np.array([np.interp(s_m, arcs, points[:, 0]), np.interp(s_m, arcs, points[:, 1])])


def _project(points: np.ndarray, arcs: np.ndarray, position: np.ndarray, near_m: float) -> float:
    """The arc length of the polyline's point closest to ``position``, among the legs within a
    few leads of ``near_m`` (so that a path that comes back on itself does not jump)."""
    window = 4.0 * MIN_LEAD_M + float(np.max(np.diff(arcs), initial=0.0))
    best_s, best_distance = near_m, np.inf
    for k in range(len(points) - 1):
        if arcs[k + 1] < near_m - window or arcs[k] > near_m + window:
            continue
        leg = points[k + 1] - points[k]
        length2 = float(leg @ leg)
        fraction = 0.0 if length2 == 0.0 else float((position - points[k]) @ leg / length2)
        fraction = min(max(fraction, 0.0), 1.0)
        distance = float(np.hypot(*(points[k] + fraction * leg - position)))
        if distance < best_distance:
            best_s = float(arcs[k] + fraction * (arcs[k + 1] - arcs[k]))
            best_distance = distance
    return best_s


def setpoint(
    path: VesselPath, t_s: float, position: tuple[float, float], *, max_speed: float
) -> Setpoint:
    """The point to stream and the speed to set for a vessel at ``position`` (ENU m), ``t_s``
    seconds after its plan's time (see the module docstring)."""
    times, points = _arrays(path)
    arcs = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))))
    t = min(max(t_s, float(times[0])), float(times[-1]))
    scheduled_s = float(np.interp(t, times, arcs))
    leg = min(int(np.searchsorted(times, t, side="right")) - 1, len(times) - 2)
    leg_speed = 0.0
    if t_s < times[-1]:
        leg_speed = float((arcs[leg + 1] - arcs[leg]) / (times[leg + 1] - times[leg]))
    boat_s = _project(points, arcs, np.asarray(position, dtype=float), scheduled_s)
    behind = scheduled_s - boat_s
    ahead_s = max(scheduled_s + max(LEAD_S * leg_speed, MIN_LEAD_M), boat_s + MIN_LEAD_M)
    east, north = _along(points, arcs, ahead_s)
    scheduled = _along(points, arcs, scheduled_s)
    speed = min(max(leg_speed + CATCH_UP_GAIN * behind, MIN_SPEED_M_S), max_speed)
    return Setpoint(
        float(east), float(north), float(speed), (float(scheduled[0]), float(scheduled[1])), behind
    )


class GuidedPort(VesselPort, Protocol):
    """A vessel the daemon drives in GUIDED; every call is bounded by its timeout, thread-safe."""

    def engage_guided(self, *, timeout_s: float) -> None:
        """Arm it (if so configured), switch it to GUIDED (nothing if it is in GUIDED), and ask
        for its POSITION_TARGET_GLOBAL_INT once a second; raise VesselError."""
        ...

    def set_position_target(self, lat: float, lon: float, *, timeout_s: float) -> None:
        """Send a position target (degrees) and wait until the vessel reports it as its own;
        raise VesselError."""
        ...

    def send_position_target(self, lat: float, lon: float) -> None:
        """Send a position target (degrees) and return (streaming; never blocks for long)."""
        ...

    def change_speed(self, speed_m_s: float, *, timeout_s: float) -> None:
        """DO_CHANGE_SPEED, confirmed by its COMMAND_ACK; raise VesselError."""
        ...


@dataclass(frozen=True)
class _Assignment:
    plan_id: str
    path: VesselPath
    plan_time: float
    take_over: bool = True


class GuidedWorker(VesselExecutor[GuidedPort]):
    """One vessel's executor in GUIDED (see the module docstring).

    ``clock`` tells the time in the estimates' time base (a plan's ``time`` is in it); ``datum``
    turns the path's points into WGS84. ``status`` says what it is doing, ``taken`` whether the
    vessel's last reported target is one of the points it sent (None: no report yet).
    """

    def __init__(
        self,
        port: GuidedPort,
        planlog: PlanLog,
        datum: Datum,
        *,
        clock: Callable[[], float],
        max_speed: float,
        command_timeout_s: float,
        retries: int,
        backoff_initial_s: float,
        backoff_max_s: float,
        on_change: Callable[[], None] = lambda: None,
        health: ThreadHealth | None = None,
    ) -> None:
        self._datum = datum
        self._clock = clock
        self._max_speed = max_speed
        self._timeout_s = command_timeout_s
        self._retries = retries
        self._backoff_initial_s = backoff_initial_s
        self._backoff_max_s = backoff_max_s
        self._desired: _Assignment | None = None
        self._engaged: _Assignment | None = None
        self._boots = 0  # the reboots of the vessel seen (VesselSnapshot.boots)
        self._given_up: _Assignment | None = None
        self._sent: deque[tuple[int, int]] = deque(maxlen=_REPORTS_KEPT)
        self._sent_at = -np.inf
        self._speed: float | None = None  # set while it drove, since it entered GUIDED
        self.taken: bool | None = None
        super().__init__(port, planlog, on_change=on_change, health=health)

    def assign(
        self, plan_id: str, path: VesselPath, plan_time: float, *, take_over: bool = True
    ) -> None:
        """Drive the vessel along ``path`` of plan ``plan_id``, made at ``plan_time``; with
        ``take_over`` False a vessel that was switched out of GUIDED is left as it is."""
        with self._wake:
            self._desired = _Assignment(plan_id, path, plan_time, take_over)
            self._wake.notify_all()

    def release(self) -> None:
        """Stream no more (the vessel is in no plan): it reaches its last target and keeps
        station there."""
        with self._wake:
            self._desired = None
            self._wake.notify_all()
        self._set_state(WorkerState.IDLE)

    def restart(self) -> None:
        """Put the vessel back into GUIDED on its path (after a hold)."""
        with self._wake:
            self._engaged = None
            self._wake.notify_all()

    @property
    def held_plan(self) -> str | None:
        """The plan whose path the vessel follows (None: none)."""
        engaged, desired = self._engaged, self._desired
        return None if engaged is None or desired is None else desired.plan_id

    def _set_state(
        self, state: WorkerState, error: str | None = None, *, retry_in_s: float | None = None
    ) -> None:
        status = WorkerStatus.now(state, error, retry_in_s)
        if status != self.status:
            self.status = status
            self._on_change()

    def _pause(self, seconds: float, assignment: _Assignment | None) -> bool:
        """Wait ``seconds`` (wall) unless stopped or given another path; True if it ran out."""
        deadline = time.monotonic() + seconds
        with self._wake:
            while not self._stopping and self._desired is assignment:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return True
                self._wake.wait(left)
        return False

    def _run(self) -> None:
        while not self._stopping:
            desired = self._desired
            try:
                if desired is not None and desired is not self._given_up:
                    self._turn(desired)
            except Exception as exc:  # not the vessel's doing (a full disk, a bug): go on
                self._health.fault(self._name, exc)
                self._set_state(WorkerState.FAULT, f"{type(exc).__name__}: {exc}")
                self._pause(_FAULT_PAUSE_S, desired)
            self._pause(_POLL_S, desired)

    def _turn(self, assignment: _Assignment) -> None:
        snapshot = self.port.snapshot()
        if snapshot.link != LinkState.ONLINE:
            self._set_state(WorkerState.WAITING_FOR_LINK, self.last_error)
            return
        if snapshot.boots != self._boots:  # out of GUIDED by a reboot, not by its operator
            self._boots = snapshot.boots
            self._engaged = None
        engaged = self._engaged
        in_guided = snapshot.mode == "GUIDED" and snapshot.armed
        if engaged is None or (engaged.plan_id != assignment.plan_id and not in_guided):
            if self._paused:
                self._set_state(WorkerState.PAUSED, self.last_error)
                return
            if engaged is None or assignment.take_over:
                self._engage(assignment)
            else:  # someone switched it out of GUIDED: theirs until the operator replans
                self._engaged = assignment
            return
        if snapshot.mode is not None and not in_guided:
            self._engaged = assignment
            self._speed = None  # back in GUIDED, its speed is WP_SPEED again
            return  # nothing streamed to a vessel someone else commands
        if engaged.plan_id != assignment.plan_id and self._clock() < assignment.plan_time:
            assignment = engaged  # the new path starts where this one takes the vessel by then
        self._engaged = assignment  # a vessel that follows a path goes on with the next one
        if self._clock() - self._sent_at >= STREAM_INTERVAL_S:
            self._stream(assignment, snapshot)

    def _setpoint(self, assignment: _Assignment, snapshot: VesselSnapshot) -> Setpoint | None:
        if snapshot.lat is None or snapshot.lon is None:
            return None
        east, north = geodetic2enu(snapshot.lat, snapshot.lon, self._datum)
        return setpoint(
            assignment.path,
            self._clock() - assignment.plan_time,
            (float(east), float(north)),
            max_speed=self._max_speed,
        )

    def _target(self, point: Setpoint) -> tuple[int, int]:
        """The point as (lat, lon) x 1e7, as it goes out (and comes back in reports)."""
        lat, lon = enu2geodetic(point.east, point.north, self._datum)
        return deg_to_e7(float(lat)), deg_to_e7(float(lon))

    def _drives_to(self, point: Setpoint, snapshot: VesselSnapshot) -> bool:
        """True if ``point``, sent as a target, is one the vessel drives to: at least
        ACTIVE_TARGET_M from where it was in ``snapshot``."""
        if snapshot.lat is None or snapshot.lon is None:
            return False
        east, north = geodetic2enu(snapshot.lat, snapshot.lon, self._datum)
        return float(np.hypot(point.east - east, point.north - north)) >= ACTIVE_TARGET_M

    def _set_speed(self, point: Setpoint, snapshot: VesselSnapshot) -> None:
        """DO_CHANGE_SPEED to ``point.speed`` after the target ``point`` went, if the vessel
        drives to it and the speed is not set already (within SPEED_STEP_M_S); a refusal leaves
        it for the next target. A vessel that does not answer raises VesselError."""
        if not self._drives_to(point, snapshot):
            return  # keeping station: Rover would take the speed and not use it
        if self._speed is not None and abs(point.speed - self._speed) <= SPEED_STEP_M_S:
            return
        try:
            self.port.change_speed(point.speed, timeout_s=self._timeout_s)
        except VesselError as exc:
            if not exc.cause.startswith("MAV_RESULT_"):
                raise
            log.debug("%s: speed %.1f m/s refused: %s", self.port.vessel_id, point.speed, exc)
            return
        self._speed = point.speed

    def _engage(self, assignment: _Assignment) -> None:
        """GUIDED, the first target confirmed and the speed set; retried with backoff, then given
        up until the next plan."""
        backoff = self._backoff_initial_s
        for attempt in range(1, self._retries + 2):
            snapshot = self.port.snapshot()
            point = self._setpoint(assignment, snapshot)
            if point is None:
                self._set_state(WorkerState.WAITING_FOR_LINK, "no position yet")
                return
            upload_id = self._planlog.start_upload(assignment.plan_id, self.port.vessel_id, attempt)
            try:
                self._set_state(WorkerState.ENGAGING, self.last_error)
                with self._commanding:
                    if self._paused:  # a hold came: engaged again after the pause
                        self._planlog.end_upload(upload_id, "paused", "a hold came first")
                        self._set_state(WorkerState.PAUSED, self.last_error)
                        return
                    self.port.engage_guided(timeout_s=self._timeout_s)
                self._speed = None  # entering GUIDED reset it to WP_SPEED
                lat_e7, lon_e7 = self._target(point)
                self.port.set_position_target(lat_e7 / 1e7, lon_e7 / 1e7, timeout_s=self._timeout_s)
                self._sent.append((lat_e7, lon_e7))
                self._sent_at = self._clock()
                self._set_speed(point, snapshot)
            except VesselError as exc:
                self._planlog.end_upload(upload_id, exc.cause, exc.detail)
                log.warning("%s: GUIDED attempt %d failed: %s", self.port.vessel_id, attempt, exc)
                self._set_state(WorkerState.RETRYING, str(exc), retry_in_s=backoff)
                if not self._pause(backoff, assignment):
                    return
                backoff = min(2.0 * backoff, self._backoff_max_s)
                continue
            self._planlog.end_upload(
                upload_id,
                "ok",
                "guided: target taken, speed set"
                if self._speed is not None
                else "guided: target taken",
            )
            self.uploads += 1
            self._engaged = assignment
            self.taken = True
            self._set_state(WorkerState.FOLLOWING)
            log.info(
                "%s: in GUIDED on the path of plan %s", self.port.vessel_id, assignment.plan_id
            )
            return
        self._given_up = assignment
        self._set_state(WorkerState.FAILED, self.last_error)

    def _stream(self, assignment: _Assignment, snapshot: VesselSnapshot) -> None:
        point = self._setpoint(assignment, snapshot)
        if point is None:
            return
        lat_e7, lon_e7 = self._target(point)
        try:
            self.port.send_position_target(lat_e7 / 1e7, lon_e7 / 1e7)
        except VesselError as exc:
            self._set_state(WorkerState.WAITING_FOR_LINK, str(exc))
            return
        self._sent.append((lat_e7, lon_e7))
        self._sent_at = self._clock()
        if snapshot.target_lat is not None and snapshot.target_lon is not None:
            self.taken = (
                deg_to_e7(snapshot.target_lat),
                deg_to_e7(snapshot.target_lon),
            ) in self._sent
        try:
            self._set_speed(point, snapshot)
        except VesselError as exc:  # no answer: the next target tries again
            log.debug("%s: speed %.1f m/s: %s", self.port.vessel_id, point.speed, exc)
        self._set_state(WorkerState.FOLLOWING if self.taken is not False else WorkerState.NOT_TAKEN)


def guided_state(worker: GuidedWorker, snapshot: VesselSnapshot, plan_id: str | None) -> str:
    """What the vessel does with its path, from what it reports: ``following`` (its reported
    target is one the worker sent), ``target not taken``, ``stopped in MODE`` outside GUIDED,
    otherwise what the worker is doing (``setting GUIDED``, ``retrying in ... s``, ...)."""
    doing = worker.doing()
    if plan_id is None or worker.held_plan != plan_id:
        return doing
    if snapshot.mode != "GUIDED":
        return doing if snapshot.mode is None else f"stopped in {snapshot.mode}"
    return doing
