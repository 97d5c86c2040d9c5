"""What the console knows about the fleet, folded from the bus; what the page is sent. No I/O here.

:class:`ConsoleModel` takes decoded messages (the planner's status and plans, the targets'
estimates, the simulator's truth) with the wall time they arrived, and keeps the latest of each,
every vessel's and target's recent track, F and the mean CRLB over the last half hour, and the plan
history. :meth:`ConsoleModel.frame` turns that into one :class:`Frame` for the page: the latest
state in full, and of every history only what was added after the version the page already has
(``since``), so that an update stays small whatever the length of the tracks.

Everything is in the planner's local East-North frame (metres, east x, north y, the datum of the
planner's status); ellipses are the estimates' 1-sigma ellipses (:func:`ellipse_axes`).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from protocol.messages import (
    FormationPlan,
    PlannerStatus,
    TargetEstimate,
    TargetTruth,
    VesselState,
)

__all__ = [
    "ConsoleModel",
    "Frame",
    "PlanEntry",
    "PlannerView",
    "TargetView",
    "TruthView",
    "VesselView",
    "distance_to_path",
    "ellipse_axes",
    "plan_kind",
]

Point = tuple[float, float]
T = TypeVar("T")


class _View(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class VesselView(_View):
    """One vessel on the map and in the table. ``path``: its planned positions in horizon mode
    (the plan's VesselPath, from where it was at the plan to its slot; empty for a static plan);
    ``distance``: to the slot or, with a path, to the path (m)."""

    id: str
    link: str
    mode: str | None
    east: float | None
    north: float | None
    heading: float | None
    slot: Point | None
    path: list[Point]
    distance: float | None
    mission: str
    last_error: str | None


class TargetView(_View):
    """One target: its latest estimate, 1-sigma ellipse (semi-axes m, angle of the major axis in
    degrees counter-clockwise from east), age (s, the planner's) and CRLB RMSE now and at the
    plan (m)."""

    id: str
    east: float | None
    north: float | None
    ellipse: tuple[float, float, float] | None
    estimate_time: float | None
    age_s: float | None
    crlb_now: float | None
    crlb_plan: float | None


class TruthView(_View):
    """The simulator's ground truth of one vessel or target (heading only for vessels)."""

    id: str
    east: float
    north: float
    heading: float | None = None


class PlannerView(_View):
    """The planner daemon as its latest status says; ``received`` is the console's wall time."""

    state: str
    paused: bool
    replans: int
    uploads: int
    objective_now: float | None
    objective_plan: float | None
    plan_id: str | None
    plan_reason: str | None
    received: float
    policy: str | None = None  # why it holds or what it waits for (PlannerStatus.policy)


class PlanEntry(_View):
    """One plan of the history: when the console heard it (``received``, its wall time), why, F
    before and after. ``with_status``: heard only in the planner's status, not published on its
    own while the console listened (the plan of the status the console joined with): it was made
    some time before ``received``, which the console cannot know on its clock. ``time``: the
    plan's own time, in the estimates' time base (the simulator's seconds in a simulation)."""

    plan_id: str
    received: float
    with_status: bool
    time: float
    kind: str
    reason: str
    objective_before: float | None
    objective: float | None
    vessels: int


class Frame(_View):
    """One message to the page. ``reset``: the histories are complete (a page's first frame);
    otherwise they hold what came after the page's version. ``tracks``: points, a None between
    two a break (the source restarted: no line from where the old run left the target).
    ``metrics``: (wall time, F now, F planned, mean CRLB now) rows."""

    type: str = "frame"
    version: int
    reset: bool
    time: float
    planner: PlannerView | None
    datum: Point | None
    area: list[Point] | None
    vessels: list[VesselView]
    targets: list[TargetView]
    truth_vessels: list[TruthView]
    truth_targets: list[TruthView]
    tracks: dict[str, list[Point | None]]
    metrics: list[tuple[float, float | None, float | None, float | None]]
    plans: list[PlanEntry]


def ellipse_axes(covariance: np.ndarray) -> np.ndarray:
    """The 1-sigma ellipses of 2x2 covariances (..., 2, 2): (..., 3) semi-major and semi-minor
    axis (sqrt of the eigenvalues) and the major axis' angle, degrees counter-clockwise from east.

    For P = [[a, b], [b, d]]: lambda = (a + d)/2 +- sqrt(((a - d)/2)^2 + b^2) and
    theta = atan2(2 b, a - d) / 2 (the eigen-decomposition of a symmetric 2x2 matrix).
    """
    cov = np.asarray(covariance, dtype=float)
    a, b, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    mean = 0.5 * (a + d)
    radius = np.hypot(0.5 * (a - d), b)
    major = np.sqrt(mean + radius)
    minor = np.sqrt(np.maximum(mean - radius, 0.0))
    angle = np.degrees(0.5 * np.arctan2(2.0 * b, a - d))
    return np.stack([major, minor, angle], axis=-1)


def distance_to_path(point: Point, path: list[Point]) -> float:
    """The distance (m) from ``point`` to the polyline ``path`` (one point: to that point)."""
    p = np.asarray(point, dtype=float)
    vertices = np.asarray(path, dtype=float)
    if len(vertices) == 1:
        return float(np.hypot(*(p - vertices[0])))
    start, end = vertices[:-1], vertices[1:]
    leg = end - start
    length2 = np.maximum(np.einsum("ij,ij->i", leg, leg), 1e-12)
    along = np.clip(np.einsum("ij,ij->i", p - start, leg) / length2, 0.0, 1.0)
    nearest = start + along[:, None] * leg
    return float(np.min(np.hypot(*(p - nearest).T)))


_PLAN_KINDS = (
    ("first", "first"),
    ("operator", "operator"),
    ("drift", "drift"),
    ("period", "period"),
)


def plan_kind(reason: str) -> str:
    """The kind of a plan from its reason: first, operator, drift, period, vessel lost, vessel
    back (a fleet change with both: lost), resumed (a plan logged before a restart) or other."""
    text = reason.lower()
    for prefix, kind in _PLAN_KINDS:
        if text.startswith(prefix):
            return kind
    if "lost" in text:
        return "vessel lost"
    if "back" in text:
        return "vessel back"
    return "other"


RESTART_S = 10.0
"""An estimate older by this much (s) than the one held, twice in a row and in order, is of a
source that restarted, its clock back at zero (the daemon's rule, with its ``[limits] restart_s``
default): taken from then on."""


class _History(Generic[T]):
    """An append-only sequence of at most ``capacity`` items, each with the model version it was
    added at, so that a page can be sent what it has not seen."""

    def __init__(self, capacity: int) -> None:
        self._items: deque[tuple[int, T]] = deque(maxlen=capacity)

    def append(self, version: int, item: T) -> None:
        self._items.append((version, item))

    def last(self) -> T | None:
        return self._items[-1][1] if self._items else None

    def __iter__(self) -> Iterator[T]:
        return (item for _, item in self._items)

    def since(self, version: int) -> list[T]:
        newer = []
        for added, item in reversed(self._items):
            if added <= version:
                break
            newer.append(item)
        newer.reverse()
        return newer

    def drop_older(self, keep: Callable[[T], bool]) -> None:
        while self._items and not keep(self._items[0][1]):
            self._items.popleft()


class _Track:
    """A recent track: points at least ``spacing_m`` apart, at most ``capacity`` of them (a
    break, None, counts as one)."""

    def __init__(self, capacity: int, spacing_m: float) -> None:
        self.points: _History[Point | None] = _History(capacity)
        self._spacing_m = spacing_m

    def add(self, version: int, east: float, north: float) -> bool:
        last = self.points.last()
        if last is not None and math.hypot(east - last[0], north - last[1]) < self._spacing_m:
            return False
        self.points.append(version, (round(east, 2), round(north, 2)))
        return True

    def split(self, version: int) -> None:
        """End the track here: the next point is not joined to the last."""
        if self.points.last() is not None:
            self.points.append(version, None)


def _rounded(value: float | None, digits: int = 4) -> float | None:
    return None if value is None else round(value, digits)


class ConsoleModel:
    """The console's state (see the module docstring). Thread-safe: the bus thread folds, the web
    server's loop takes frames.

    Tracks keep ``track_points`` points ``track_spacing_m`` apart; F and the CRLB are kept for
    ``history_s`` seconds of wall time (the plot's half hour); the plan history its last
    ``plan_entries`` plans.
    """

    def __init__(
        self,
        *,
        track_points: int = 600,
        track_spacing_m: float = 0.5,
        history_s: float = 1800.0,
        plan_entries: int = 200,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._lock = threading.Lock()
        self._clock = clock
        self._track_points = track_points
        self._track_spacing_m = track_spacing_m
        self._history_s = history_s
        self.version = 0
        self._status: PlannerStatus | None = None
        self._status_received = 0.0
        self._estimates: dict[str, TargetEstimate] = {}
        self._restart_candidates: dict[str, TargetEstimate] = {}  # the first of two, by target
        self._ellipses: dict[str, tuple[float, float, float]] = {}
        self._truth_vessels: dict[str, TruthView] = {}
        self._truth_targets: dict[str, TruthView] = {}
        self._truth_times: dict[str, float] = {}  # the latest truth's time, by track
        self._tracks: dict[str, _Track] = {}
        self._metrics: _History[tuple[float, float | None, float | None, float | None]] = _History(
            capacity=100_000
        )
        self._plans: _History[PlanEntry] = _History(plan_entries)

    # Folding -----------------------------------------------------------------------------------

    def fold_status(self, status: PlannerStatus, received: float | None = None) -> None:
        """Take the planner's status: vessels, targets, plan, F; a track point per vessel."""
        received = self._clock() if received is None else received
        with self._lock:
            self.version += 1
            self._status = status
            self._status_received = received
            for vessel in status.vessels:
                if vessel.east is not None and vessel.north is not None:
                    self._track(f"vessel/{vessel.vessel}").add(
                        self.version, vessel.east, vessel.north
                    )
            if status.plan is not None:
                self._add_plan(status.plan, received, with_status=True)
            bounds = [t.crlb_rmse_now for t in status.targets if t.crlb_rmse_now is not None]
            self._metrics.append(
                self.version,
                (
                    round(received, 3),
                    _rounded(status.objective_now),
                    _rounded(None if status.plan is None else status.plan.objective),
                    _rounded(float(np.mean(bounds)) if bounds else None),
                ),
            )
            self._metrics.drop_older(lambda row: row[0] >= received - self._history_s)

    def fold_plan(self, plan: FormationPlan, received: float | None = None) -> None:
        """Take a plan the planner published (each new plan once in the history)."""
        received = self._clock() if received is None else received
        with self._lock:
            self.version += 1
            self._add_plan(plan, received, with_status=False)

    def fold_estimate(self, estimate: TargetEstimate) -> None:
        """Take a target's estimate. One older than the one held is ignored, unless its source
        restarted (:data:`RESTART_S`): else the map would keep the old run's AUVs for as long as
        that run had lasted. A restart breaks the target's track (no line from where the old
        run left it)."""
        with self._lock:
            held = self._estimates.get(estimate.target)
            candidate = self._restart_candidates.pop(estimate.target, None)
            restarted = False
            if held is not None and estimate.time < held.time:
                if estimate.time >= held.time - RESTART_S:
                    return  # out of order
                if candidate is None or estimate.time < candidate.time:
                    self._restart_candidates[estimate.target] = estimate
                    return
                restarted = True
            self.version += 1
            track = self._track(f"target/{estimate.target}")
            if restarted:
                track.split(self.version)
            self._estimates[estimate.target] = estimate
            axes = ellipse_axes(np.array(estimate.covariance))
            self._ellipses[estimate.target] = (
                round(float(axes[0]), 4),
                round(float(axes[1]), 4),
                round(float(axes[2]), 2),
            )
            track.add(self.version, estimate.east, estimate.north)

    def fold_truth(self, truth: TargetTruth | VesselState) -> None:
        """Take the simulator's truth of a target or a vessel; its time back by more than
        :data:`RESTART_S` (the simulator restarted) breaks its track."""
        with self._lock:
            self.version += 1
            if isinstance(truth, TargetTruth):
                name = f"truth-target/{truth.target}"
                self._truth_targets[truth.target] = TruthView(
                    id=truth.target, east=truth.east, north=truth.north
                )
            else:
                name = f"truth-vessel/{truth.vessel}"
                self._truth_vessels[truth.vessel] = TruthView(
                    id=truth.vessel, east=truth.east, north=truth.north, heading=truth.heading
                )
            track = self._track(name)
            if truth.time < self._truth_times.get(name, truth.time) - RESTART_S:
                track.split(self.version)
            self._truth_times[name] = truth.time
            track.add(self.version, truth.east, truth.north)

    def _track(self, name: str) -> _Track:
        track = self._tracks.get(name)
        if track is None:
            track = self._tracks[name] = _Track(self._track_points, self._track_spacing_m)
        return track

    def _add_plan(self, plan: FormationPlan, received: float, *, with_status: bool) -> None:
        # Heard twice (on its own and in the status) within moments: among the plans kept. A
        # set of every id heard would grow for as long as the console runs.
        if any(entry.plan_id == plan.plan_id for entry in self._plans):
            return
        self._plans.append(
            self.version,
            PlanEntry(
                plan_id=plan.plan_id,
                received=round(received, 3),
                with_status=with_status,
                time=plan.time,
                kind=plan_kind(plan.reason),
                reason=plan.reason,
                objective_before=_rounded(plan.objective_before),
                objective=_rounded(plan.objective),
                vessels=len(plan.slots),
            ),
        )

    # The page's frame --------------------------------------------------------------------------

    def now(self) -> float:
        """The console's wall time (s), the clock frames are stamped with."""
        return self._clock()

    def frame(self, since: int = 0) -> Frame:
        """Everything the page shows; histories complete (``since`` 0) or after ``since``."""
        with self._lock:
            return self._frame(since)

    def _frame(self, since: int) -> Frame:
        status = self._status
        plan = None if status is None else status.plan
        paths = {
            path.vessel: [(round(p.east, 2), round(p.north, 2)) for p in path.points]
            for path in (plan.paths if plan is not None and plan.paths else [])
        }
        vessels = []
        for vessel in [] if status is None else status.vessels:
            path = paths.get(vessel.vessel, [])
            distance = vessel.distance_to_slot
            if path and vessel.east is not None and vessel.north is not None:
                distance = distance_to_path((vessel.east, vessel.north), path)
            vessels.append(
                VesselView(
                    id=vessel.vessel,
                    link=vessel.online,
                    mode=vessel.mode,
                    east=_rounded(vessel.east, 2),
                    north=_rounded(vessel.north, 2),
                    heading=_rounded(vessel.heading, 1),
                    slot=None
                    if vessel.slot_east is None or vessel.slot_north is None
                    else (round(vessel.slot_east, 2), round(vessel.slot_north, 2)),
                    path=path,
                    distance=_rounded(distance, 2),
                    mission=vessel.mission,
                    last_error=vessel.last_error,
                )
            )
        planned = {} if status is None else {t.target: t for t in status.targets}
        target_ids = list(planned) + sorted(set(self._estimates) - set(planned))
        targets = []
        for target_id in target_ids:
            estimate = self._estimates.get(target_id)
            known = planned.get(target_id)
            where = estimate if estimate is not None else known
            east = None if where is None else where.east
            north = None if where is None else where.north
            targets.append(
                TargetView(
                    id=target_id,
                    east=_rounded(east, 2),
                    north=_rounded(north, 2),
                    ellipse=self._ellipses.get(target_id),
                    estimate_time=None if estimate is None else estimate.time,
                    age_s=None if known is None else _rounded(known.age_s, 1),
                    crlb_now=None if known is None else _rounded(known.crlb_rmse_now),
                    crlb_plan=None if known is None else _rounded(known.crlb_rmse),
                )
            )
        planner = None
        if status is not None:
            planner = PlannerView(
                state=status.state,
                paused=status.paused,
                replans=status.replans,
                uploads=status.uploads,
                objective_now=_rounded(status.objective_now),
                objective_plan=None if plan is None else _rounded(plan.objective),
                plan_id=None if plan is None else plan.plan_id,
                plan_reason=None if plan is None else plan.reason,
                received=round(self._status_received, 3),
                policy=status.policy,
            )
        tracks = {}
        for name, track in self._tracks.items():
            points = track.points.since(since)
            if points:
                tracks[name] = points
        return Frame(
            version=self.version,
            reset=since == 0,
            time=round(self.now(), 3),
            planner=planner,
            datum=None if status is None else status.datum,
            area=None if status is None else status.area,
            vessels=vessels,
            targets=targets,
            truth_vessels=sorted(self._truth_vessels.values(), key=lambda v: v.id),
            truth_targets=sorted(self._truth_targets.values(), key=lambda v: v.id),
            tracks=tracks,
            metrics=self._metrics.since(since),
            plans=self._plans.since(since),
        )
