"""The planner daemon's core: latest state, replan policy, execution, status. No sockets here.

:class:`PlannerDaemon` is fed raw estimate payloads (``ingest_estimate``, from any thread), reads
its vessels through :class:`~mission_planner.service.vessels.VesselPort` objects, decides on one
loop thread when to replan, and hands each vessel's mission to that vessel's worker thread, which
uploads it, starts it, retries with backoff, and uploads it again if the vessel stops holding it. The zenoh adapter (service/node.py) only moves bytes
between the bus and this object.

Threads: the loop thread (policy and planning), one worker per vessel (blocking MAVLink
transfers), and whoever calls ``ingest_estimate``, ``status`` or ``request_replan``. Shared state
is guarded by one lock that is never held while calling a vessel, the plan log's writer, or a
callback. Every thread is named in ``health`` (service/health.py): a fault is counted and the
thread goes on; a thread that dies is reported to its ``on_death``.

Valid estimates pass the EstimateGate (service/ingest.py: future, uncertain, jump, stale,
restarted) before the planner uses them; operator requests pass a RateLimiter.
"""

from __future__ import annotations

import logging
import os
import queue
import socket
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field

import numpy as np

from mission_planner.formation import FormationError, FormationResult
from mission_planner.plan import formation_plan, solve
from mission_planner.service.config import PlannerConfig
from mission_planner.service.health import ThreadHealth
from mission_planner.service.ingest import EstimateGate, RateLimiter, Verdict
from mission_planner.service.planlog import PlanLog
from mission_planner.service.policy import (
    PolicyState,
    arrival_time,
    decide,
    measure_drift,
    predict_positions,
    re_place,
    targets_move,
)
from mission_planner.service.vessels import LinkState, VesselError, VesselPort, VesselSnapshot
from protocol import keys
from protocol.geo import geodetic2enu
from protocol.messages import (
    DecodeError,
    EstimateCounts,
    FormationPlan,
    PlannerStatus,
    RejectedCounts,
    ReplanError,
    ReplanRequest,
    SimClock,
    TargetEstimate,
    TargetStatus,
    VesselStatus,
    decode,
)
from protocol.missions import MissionItem, slot_mission

__all__ = ["PlannerDaemon", "RejectionCounter", "VesselWorker"]

log = logging.getLogger("auvloc.planner")

_REJECT_LOG_INTERVAL_S = 10.0
_SIM_CLOCK_FRESH_S = 30.0  # a simulator clock heard this recently is the estimates' time base
_FAULT_PAUSE_S = 1.0  # a vessel worker that met an unexpected fault waits this before retrying


class RejectionCounter:
    """Counts rejected input per cause; logs the first of each cause, then at most once per
    interval with the count since (so that a flood of bad input cannot flood the log)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._last_logged: dict[str, tuple[float, int]] = {}

    def reject(self, cause: str, detail: str) -> None:
        """Count one rejected payload, and maybe log it."""
        now = self._clock()
        with self._lock:
            count = self._counts.get(cause, 0) + 1
            self._counts[cause] = count
            logged_at, logged_count = self._last_logged.get(cause, (-np.inf, 0))
            due = now - logged_at >= _REJECT_LOG_INTERVAL_S
            if due:
                self._last_logged[cause] = (now, count)
        if due:
            log.warning(
                "rejected input (%s): %s [%d of this cause so far, %d since last report]",
                cause,
                detail,
                count,
                count - logged_count,
            )

    def counts(self) -> RejectedCounts:
        """The total and the count per cause."""
        with self._lock:
            by_cause = dict(self._counts)
        return RejectedCounts(total=sum(by_cause.values()), by_cause=by_cause)


@dataclass
class _Assignment:
    plan_id: str
    items: list[MissionItem]
    check_held: bool = False


_MONITOR_INTERVAL_S = 1.0
_SETTLE_S = 3.0  # after a transfer: MISSION_CURRENT from before it may still be in the state


class VesselWorker:
    """One vessel's executor: uploads the latest assigned mission, starts it, retries with backoff,
    and keeps watching that the vessel still holds it.

    A new assignment supersedes an old one between transfers; a transfer in flight is always
    finished (or timed out) and logged, also at shutdown. After ``retries`` failed retries the
    vessel shows as failed until it is given another mission. Once a mission is held, the worker
    looks at the vessel every second: when its MISSION_CURRENT counts other items than the
    mission's (a reboot or restart that lost it, someone else's upload) or, every
    ``verify_interval_s`` (0: never), a download shows other items, the mission is uploaded and
    started again.
    """

    def __init__(
        self,
        port: VesselPort,
        planlog: PlanLog,
        *,
        upload_timeout_s: float,
        retries: int,
        backoff_initial_s: float,
        backoff_max_s: float,
        auto_start: bool,
        verify_interval_s: float = 0.0,
        on_change: Callable[[], None] = lambda: None,
        health: ThreadHealth | None = None,
    ) -> None:
        self.port = port
        self._planlog = planlog
        self._upload_timeout_s = upload_timeout_s
        self._retries = retries
        self._backoff_initial_s = backoff_initial_s
        self._backoff_max_s = backoff_max_s
        self._auto_start = auto_start
        self._verify_interval_s = verify_interval_s
        self._on_change = on_change
        self._wake = threading.Condition()
        self._desired: _Assignment | None = None
        self._held: _Assignment | None = None
        self._given_up: _Assignment | None = None
        self._stopping = False
        self._settled_at = 0.0
        self._verified_at = 0.0
        self._uploads_again = 0
        self.state = "idle"
        self.last_error: str | None = None
        self.uploads = 0
        self._health = health or ThreadHealth()
        self._name = f"vessel-{port.vessel_id}"
        self._thread = self._health.thread(self._name, self._run)

    def start(self) -> None:
        """Start the worker thread."""
        self._thread.start()

    def assign(self, plan_id: str, items: list[MissionItem], *, check_held: bool = False) -> None:
        """Make ``items`` this vessel's mission; ``check_held`` downloads first and skips the
        upload if the vessel already holds them (after a restart)."""
        with self._wake:
            self._desired = _Assignment(plan_id, list(items), check_held)
            self._wake.notify_all()

    def stop(self, timeout_s: float) -> bool:
        """Stop after the transfer in flight; True if the thread ended within ``timeout_s``."""
        with self._wake:
            self._stopping = True
            self._wake.notify_all()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    @property
    def held_plan(self) -> str | None:
        """The plan id whose mission the vessel is known to hold."""
        held = self._held
        return None if held is None else held.plan_id

    @property
    def held_items(self) -> int | None:
        """How many items the held mission has (None: none held)."""
        held = self._held
        return None if held is None else len(held.items)

    def _set_state(self, state: str, error: str | None = None) -> None:
        self.state = state
        self.last_error = error
        self._on_change()

    def _next(self) -> _Assignment | None:
        """The next assignment to carry out; None when stopping, or when a second has passed."""
        with self._wake:
            if self._idle():
                self._wake.wait(_MONITOR_INTERVAL_S)
            if self._stopping or self._idle():
                return None
            return self._desired

    def _idle(self) -> bool:
        desired = self._desired
        return not self._stopping and (
            desired is None or desired is self._held or desired is self._given_up
        )

    def _pause(self, seconds: float, assignment: _Assignment) -> bool:
        """Wait ``seconds`` unless stopped or superseded; True if the wait ran out."""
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
            assignment = self._next()
            try:
                if assignment is not None:
                    self._execute(assignment)
                elif not self._stopping:
                    self._watch_held()
            except Exception as exc:  # not the vessel's doing (a full disk, a bug): go on
                self._health.fault(self._name, exc)
                self._set_state("fault", f"{type(exc).__name__}: {exc}")
                if assignment is not None:
                    self._pause(_FAULT_PAUSE_S, assignment)

    def _execute(self, assignment: _Assignment) -> None:
        backoff = self._backoff_initial_s
        for attempt in range(1, self._retries + 2):
            while self.port.snapshot().link != LinkState.ONLINE:
                self._set_state("waiting for link", self.last_error)
                if not self._pause(0.2, assignment):
                    return
            upload_id = self._planlog.start_upload(assignment.plan_id, self.port.vessel_id, attempt)
            try:
                if assignment.check_held and self._holds(assignment.items):
                    self._planlog.end_upload(upload_id, "already_held", "mission matches the plan")
                    self._now_held(assignment, "held")
                    return
                self._set_state("uploading")
                self.port.upload_mission(assignment.items, timeout_s=self._upload_timeout_s)
                if self._auto_start:
                    self.port.start_mission(timeout_s=self._upload_timeout_s)
            except VesselError as exc:
                self._planlog.end_upload(upload_id, exc.cause, exc.detail)
                log.warning("%s: attempt %d failed: %s", self.port.vessel_id, attempt, exc)
                self._set_state(f"retrying in {backoff:.1f} s", str(exc))
                if not self._pause(backoff, assignment):
                    return
                backoff = min(2.0 * backoff, self._backoff_max_s)
                continue
            self._planlog.end_upload(upload_id, "ok")
            self.uploads += 1
            log.info("%s: mission of plan %s accepted", self.port.vessel_id, assignment.plan_id)
            self._now_held(assignment, "started" if self._auto_start else "uploaded")
            return
        self._given_up = assignment  # until the next assignment
        self._set_state("failed", self.last_error)

    def _now_held(self, assignment: _Assignment, state: str) -> None:
        self._held = assignment
        self._settled_at = self._verified_at = time.monotonic()
        self._set_state(state)

    def _watch_held(self) -> None:
        """Upload the held mission again if the vessel no longer holds it; each time in a row
        wait twice as long before looking again (a vessel that keeps reporting other items)."""
        held = self._held
        now = time.monotonic()
        settle_s = _SETTLE_S * 2.0 ** min(self._uploads_again, 4)
        if held is None or held is not self._desired or now - self._settled_at < settle_s:
            return
        snapshot = self.port.snapshot()
        if snapshot.link != LinkState.ONLINE:
            return
        if snapshot.mission_count is not None and snapshot.mission_count != len(held.items):
            why = f"it holds {snapshot.mission_count} mission items, the plan {len(held.items)}"
        elif self._verify_interval_s > 0 and now - self._verified_at >= self._verify_interval_s:
            self._verified_at = now
            if self._holds(held.items) is not False:
                self._uploads_again = 0
                return
            why = "its mission differs from the plan's"
        else:
            self._uploads_again = 0
            return
        log.warning("%s: %s: uploading the mission again", self.port.vessel_id, why)
        self._uploads_again += 1
        self._held = None
        held.check_held = False
        self._execute(held)

    def _holds(self, items: list[MissionItem]) -> bool | None:
        """Whether the vessel holds ``items`` (None: the download failed). Items compare by what
        drives the boat (command and position): ArduPilot keeps only some params of an item."""
        try:
            held = self.port.download_mission(timeout_s=self._upload_timeout_s)
        except VesselError as exc:
            log.info("%s: could not download its mission (%s)", self.port.vessel_id, exc)
            return None
        return len(held) == len(items) and all(
            (a.command, a.x, a.y) == (b.command, b.x, b.y) for a, b in zip(held, items, strict=True)
        )


@dataclass
class _Replan:
    request: ReplanRequest
    answer: Future = field(default_factory=Future)


class PlannerDaemon:
    """The planner (see the module docstring)."""

    def __init__(
        self,
        config: PlannerConfig,
        ports: dict[str, VesselPort],
        planlog: PlanLog,
        *,
        publish_plan: Callable[[FormationPlan], None] = lambda plan: None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        health: ThreadHealth | None = None,
    ) -> None:
        missing = [v.id for v in config.vessels if v.id not in ports]
        if missing:
            raise ValueError(f"no vessel port for {missing}")
        self.config = config
        self._ports = ports
        self._planlog = planlog
        self._publish_plan = publish_plan
        self._clock = clock
        self._datum = config.datum.geo()
        self._noise = config.noise.model()
        self._target_ids = [t.id for t in config.targets]
        self._weights = {t.id: t.weight for t in config.targets}
        self._speeds = {v.id: v.max_speed for v in config.vessels}
        self._station_radius_m = {
            v.id: v.loiter_radius + config.execution.gps_slack_m for v in config.vessels
        }
        self._wall_clock = wall_clock
        self.health = health or ThreadHealth()
        self.rejected = RejectionCounter(clock)
        limits = config.limits
        self._gate = EstimateGate(
            {t.id: t.max_speed for t in config.targets},
            future_s=limits.future_s,
            restart_s=limits.restart_s,
            max_std_m=limits.max_std_m,
        )
        self._counts = {verdict: 0 for verdict in Verdict if not verdict.refused}
        self._sim_clock: tuple[float, float] | None = None  # (sim time, our clock when heard)
        self._sim_rate = 1.0  # sim seconds per second of ours, from the last two clock samples
        self._operator_limit = RateLimiter(limits.operator_requests_per_minute, clock())
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._estimates: dict[str, tuple[TargetEstimate, float]] = {}
        self._plan: FormationPlan | None = None
        self._policy_state = PolicyState()
        self._last_gap: float | None = None
        self._last_check = -np.inf
        self._dirty = True
        self._replans = 0
        self._requests: queue.SimpleQueue[_Replan] = queue.SimpleQueue()
        execution = config.execution
        self._workers = {
            vessel_id: VesselWorker(
                port,
                planlog,
                upload_timeout_s=execution.upload_timeout_s,
                retries=execution.retries,
                backoff_initial_s=execution.backoff_initial_s,
                backoff_max_s=execution.backoff_max_s,
                auto_start=execution.auto_start,
                verify_interval_s=execution.verify_interval_s,
                on_change=self._wake.set,
                health=self.health,
            )
            for vessel_id, port in ports.items()
        }
        self._thread = self.health.thread("planner-loop", self._loop)
        self._started_at = clock()

    # Input -------------------------------------------------------------------------------------

    def ingest_estimate(self, key: str, payload: bytes) -> None:
        """Take one TargetEstimate payload from ``key``; refuse and count anything invalid."""
        namespace = self.config.zenoh.namespace
        try:
            target = keys.parse_target_estimate(namespace, key)
        except keys.KeyExprError as exc:
            self.rejected.reject("bad_key", str(exc))
            return
        if target not in self._weights:
            self.rejected.reject("unknown_target", f"{target!r} is not a configured target")
            return
        try:
            estimate = decode(TargetEstimate, payload)
        except DecodeError as exc:
            self.rejected.reject(exc.cause, f"{key}: {exc.detail}")
            return
        if estimate.target != target:
            self.rejected.reject("key_mismatch", f"{key} carries target {estimate.target!r}")
            return
        received = self._clock()
        with self._lock:
            verdict = self._gate.judge(estimate, self._reference_time(received))
            if verdict.used:
                self._estimates[target] = (estimate, received)
                self._dirty = True
            if not verdict.refused:
                self._counts[verdict] += 1
        if verdict.refused:
            self.rejected.reject(
                verdict.value,
                f"{key}: time {estimate.time:g}, at ({estimate.east:g}, {estimate.north:g})",
            )
        elif verdict is Verdict.RESTARTED:
            log.warning(
                "%s: its time went back to %g: the source restarted; taking its estimates again",
                target,
                estimate.time,
            )
        if verdict.used:
            self._wake.set()

    def ingest_clock(self, payload: bytes) -> None:
        """Take one SimClock payload: the simulator's time is then the estimates' time base."""
        try:
            clock = decode(SimClock, payload)
        except DecodeError as exc:
            self.rejected.reject(exc.cause, f"sim clock: {exc.detail}")
            return
        heard = self._clock()
        with self._lock:
            if self._sim_clock is not None:
                sim_step, our_step = clock.time - self._sim_clock[0], heard - self._sim_clock[1]
                if sim_step > 0.0 and our_step > 0.0:
                    self._sim_rate = max(1.0, sim_step / our_step)
            self._sim_clock = (clock.time, heard)

    def _reference_time(self, now: float) -> float:
        """Now in the estimates' time base: the simulator's latest clock carried forward at its
        pace (so that a dropped clock sample refuses nothing), else UNIX time."""
        if self._sim_clock is not None and now - self._sim_clock[1] <= _SIM_CLOCK_FRESH_S:
            sim_time, heard = self._sim_clock
            return sim_time + self._sim_rate * (now - heard)
        return self._wall_clock()

    # Lifecycle ---------------------------------------------------------------------------------

    def start(self) -> None:
        """Resume the last logged plan (missions the vessels hold are not sent again), start the
        workers and the loop."""
        last = self._planlog.last_plan()
        if last is not None:
            log.info("resuming plan %s (%s)", last.plan_id, last.reason)
            with self._lock:
                self._plan = last
            self._dispatch(last, check_held=True)
        for worker in self._workers.values():
            worker.start()
        self._started_at = self._clock()
        self._thread.start()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop planning, let every transfer in flight finish and be logged, then return."""
        self.health.stopping()
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout_s)
        deadline = time.monotonic() + timeout_s
        for worker in self._workers.values():
            if not worker.stop(max(deadline - time.monotonic(), 0.1)):
                log.error("%s: a transfer did not finish before shutdown", worker.port.vessel_id)
        while True:
            try:
                pending = self._requests.get_nowait()
            except queue.Empty:
                break
            pending.answer.set_result(ReplanError(error="the planner is shutting down"))

    # Operator ----------------------------------------------------------------------------------

    def request_replan(
        self, request: ReplanRequest, timeout_s: float = 10.0
    ) -> FormationPlan | ReplanError:
        """Ask the loop to replan now; the new plan, or why there is none."""
        if self._stop.is_set():
            return ReplanError(error="the planner is shutting down")
        with self._lock:
            allowed = self._operator_limit.allow(self._clock())
            wait_s = self._operator_limit.wait_s()
        if not allowed:
            limit = self.config.limits.operator_requests_per_minute
            self.rejected.reject("rate_limited", f"replan ({request.reason})")
            return ReplanError(
                error=f"rate limited: at most {limit} operator requests a minute; "
                f"the next in {wait_s:.0f} s"
            )
        pending = _Replan(request)
        self._requests.put(pending)
        self._wake.set()
        try:
            return pending.answer.result(timeout_s)
        except FutureTimeout:
            return ReplanError(error=f"no plan within {timeout_s:g} s")

    def status(self) -> PlannerStatus:
        """Everything `mission-planner status` shows."""
        now = self._clock()
        snapshots = {vessel_id: port.snapshot() for vessel_id, port in self._ports.items()}
        with self._lock:
            plan = self._plan
            estimates = dict(self._estimates)
            counts = dict(self._counts)
            state = "planning" if plan is not None else "waiting"
        slots = {} if plan is None else {slot.vessel: slot for slot in plan.slots}
        bounds = {} if plan is None else {target.id: target.crlb_rmse for target in plan.targets}
        vessels = []
        for vessel_id, snapshot in snapshots.items():
            east, north = self._enu(snapshot)
            slot = slots.get(vessel_id)
            distance = None
            if slot is not None and east is not None:
                distance = float(np.hypot(slot.east - east, slot.north - north))
            worker = self._workers[vessel_id]
            vessels.append(
                VesselStatus(
                    vessel=vessel_id,
                    online=snapshot.link.value,
                    mode=snapshot.mode,
                    east=east,
                    north=north,
                    slot_east=None if slot is None else slot.east,
                    slot_north=None if slot is None else slot.north,
                    distance_to_slot=distance,
                    mission=self._mission_state(
                        worker,
                        snapshot,
                        None if slot is None or plan is None else plan.plan_id,
                        distance,
                        self._station_radius_m[vessel_id],
                    ),
                    last_error=worker.last_error,
                    rejected_frames=snapshot.rejected_frames,
                )
            )
        targets = []
        for target_id in self._target_ids:
            entry = estimates.get(target_id)
            targets.append(
                TargetStatus(
                    target=target_id,
                    age_s=None if entry is None else now - entry[1],
                    east=None if entry is None else entry[0].east,
                    north=None if entry is None else entry[0].north,
                    crlb_rmse=bounds.get(target_id),
                )
            )
        return PlannerStatus(
            time=time.time(),
            state=state,
            vessels=vessels,
            targets=targets,
            plan=plan,
            rejected=self.rejected.counts(),
            estimates=EstimateCounts(
                accepted=counts[Verdict.ACCEPTED],
                stale=counts[Verdict.STALE],
                restarted=counts[Verdict.RESTARTED],
            ),
            threads=self.health.statuses(),
            replans=self._replans,
            uploads=sum(worker.uploads for worker in self._workers.values()),
            pid=os.getpid(),
            host=socket.gethostname(),
            plan_log=str(self._planlog.path),
        )

    @staticmethod
    def _mission_state(
        worker: VesselWorker,
        snapshot: VesselSnapshot,
        plan_id: str | None,
        distance_m: float | None,
        station_radius_m: float,
    ) -> str:
        """What the vessel does with the plan's mission, from what it reports.

        ``on station`` only within ``station_radius_m`` of its slot with the loiter item current;
        ``off station`` with the loiter item current but outside it (it drifted or was pushed
        off); ``to slot`` with the waypoint current; ``no mission`` when it reports other items
        than the mission's (lost or replaced); ``stopped in MODE`` outside AUTO; otherwise what
        the worker is doing (``uploading``, ``retrying in ...``, ``failed``, ...).
        """
        if plan_id is None or worker.held_plan != plan_id:
            return worker.state
        count = snapshot.mission_count
        if count is not None and count != worker.held_items:
            return "no mission"
        if snapshot.mode != "AUTO":
            return worker.state if snapshot.mode is None else f"stopped in {snapshot.mode}"
        if snapshot.mission_current == 0:
            return "to slot"
        if snapshot.mission_current == 1:
            if distance_m is not None and distance_m <= station_radius_m:
                return "on station"
            return "off station"
        return worker.state

    # The loop ----------------------------------------------------------------------------------

    def _loop(self) -> None:
        interval = max(self.config.policy.check_interval_s, 0.01)
        while not self._stop.is_set():
            self._wake.wait(interval)
            self._wake.clear()
            if self._stop.is_set():
                break
            with self.health.guard("planner-loop"):
                self.step()

    def _enu(self, snapshot: VesselSnapshot) -> tuple[float | None, float | None]:
        if snapshot.lat is None or snapshot.lon is None:
            return None, None
        east, north = geodetic2enu(snapshot.lat, snapshot.lon, self._datum)
        return float(east), float(north)

    def step(self) -> None:
        """One turn of the loop: answer operator requests, else apply the replan policy."""
        policy = self.config.policy
        wall = self._clock()
        snapshots = {vessel_id: port.snapshot() for vessel_id, port in self._ports.items()}
        positions = {vessel_id: self._enu(s) for vessel_id, s in snapshots.items()}
        online = [
            vessel_id
            for vessel_id, s in snapshots.items()
            if s.link == LinkState.ONLINE and positions[vessel_id][0] is not None
        ]
        with self._lock:
            fresh = {
                target: estimate
                for target, (estimate, received) in self._estimates.items()
                if wall - received <= policy.estimate_timeout_s
            }
            plan = self._plan
            dirty = self._dirty
        missing = [target for target in self._target_ids if target not in fresh]
        now = max((e.time for e in fresh.values()), default=0.0)

        while True:
            try:
                pending = self._requests.get_nowait()
            except queue.Empty:
                break
            answer = self._replan_now(
                f"operator: {pending.request.reason}",
                online,
                positions,
                fresh,
                missing,
                now,
                dry_run=pending.request.dry_run,
            )
            pending.answer.set_result(answer)
            plan = self._plan

        if (
            plan is not None
            and not missing
            and dirty
            and wall - self._last_check >= policy.check_interval_s
        ):
            with self._lock:
                self._dirty = False
            self._last_check = wall
            self._last_gap = self._drift(plan, online, positions, fresh, now)
        decision = decide(
            now=now,
            policy=policy,
            state=self._policy_state,
            missing_targets=missing,
            online=online,
            planned=None if plan is None else [slot.vessel for slot in plan.slots],
            gap=self._last_gap,
            plan_id=None if plan is None else plan.plan_id,
            configured=len(self._ports),
            waited_s=wall - self._started_at,
        )
        self._policy_state = decision.state
        if decision.replan:
            self._replan_now(
                decision.reason,
                online,
                positions,
                fresh,
                missing,
                now,
                dry_run=False,
                from_plan=plan if decision.drift else None,
            )

    def _estimates_list(self, fresh: dict[str, TargetEstimate]) -> list[TargetEstimate]:
        return [fresh[target] for target in self._target_ids]

    def _drift(
        self,
        plan: FormationPlan,
        online: list[str],
        positions: dict[str, tuple[float | None, float | None]],
        fresh: dict[str, TargetEstimate],
        now: float,
    ) -> float | None:
        planned = [s for s in plan.slots if s.vessel in online]
        if len(planned) < 2:
            return None
        estimates = self._estimates_list(fresh)
        drift = measure_drift(
            np.array([[s.east, s.north] for s in planned]),
            np.array([positions[s.vessel] for s in planned], dtype=float),
            np.array([self._speeds[s.vessel] for s in planned]),
            estimates,
            now,
            np.array([e.depth for e in estimates]),
            self._noise,
            self.config.planner,
            weights=np.array([self._weights[e.target] for e in estimates]),
            predict_arrival=self.config.policy.predict_arrival,
            planned_targets=self._planned_targets(plan),
        )
        return drift.gain if np.isfinite(drift.adjusted) else None

    def _planned_targets(self, plan: FormationPlan) -> np.ndarray | None:
        """Where ``plan`` expected each configured target (m, 2), or None if it did not say."""
        planned = {target.id: (target.east, target.north) for target in plan.targets}
        if any(target not in planned for target in self._target_ids):
            return None
        return np.array([planned[target] for target in self._target_ids])

    def _replan_now(
        self,
        reason: str,
        online: list[str],
        positions: dict[str, tuple[float | None, float | None]],
        fresh: dict[str, TargetEstimate],
        missing: list[str],
        now: float,
        *,
        dry_run: bool,
        from_plan: FormationPlan | None = None,
    ) -> FormationPlan | ReplanError:
        """Plan for the online vessels (globally; or, for drift, re-placing ``from_plan``'s
        slots locally), log it, and unless ``dry_run`` make it the plan and dispatch it."""
        if missing:
            return ReplanError(error=f"no estimate of {', '.join(missing)}")
        if len(online) < self.config.policy.min_online_vessels:
            return ReplanError(error=f"only {len(online)} vessel(s) online")
        estimates = self._estimates_list(fresh)
        vessels = np.array([positions[vessel_id] for vessel_id in online], dtype=float)
        depth = np.array([e.depth for e in estimates])
        weights = np.array([self._weights[e.target] for e in estimates])
        speeds = np.array([self._speeds[vessel_id] for vessel_id in online])
        predict = self.config.policy.predict_arrival
        lead = self.config.policy.min_interval_s / 2.0
        try:
            if from_plan is not None:
                slots = {slot.vessel: (slot.east, slot.north) for slot in from_plan.slots}
                result, targets = re_place(
                    np.array([slots[vessel_id] for vessel_id in online]),
                    vessels,
                    speeds,
                    estimates,
                    now,
                    depth,
                    self._noise,
                    self.config.planner,
                    weights=weights,
                    predict_arrival=predict,
                    planned_targets=self._planned_targets(from_plan),
                    lead_s=lead,
                )
            else:
                result, targets = self._solve(
                    estimates, vessels, speeds, depth, weights, now, lead_s=lead
                )
        except FormationError as exc:
            log.error("replan (%s) failed: %s", reason, exc)
            return ReplanError(error=str(exc))
        if not np.isfinite(result.objective):
            return ReplanError(error="no formation observes every target (F = -inf)")
        plan = formation_plan(
            result,
            datum=self._datum,
            vessel_ids=online,
            target_ids=[e.target for e in estimates],
            targets=targets,
            depth_m=depth,
            plan_id=uuid.uuid4().hex[:12],
            time=now,
            reason=reason + (" (dry run)" if dry_run else ""),
        )
        present = [positions[vessel_id] for vessel_id in online]
        inputs = {
            "estimates": [e.model_dump(mode="json", by_alias=True) for e in estimates],
            "vessels": {vessel_id: list(p) for vessel_id, p in zip(online, present, strict=True)},
            "dry_run": dry_run,
        }
        self._planlog.record_plan(
            plan, inputs, executed=not dry_run, dry_runs_kept=self.config.log.dry_runs_kept
        )
        log.info(
            "plan %s (%s): F %.4f -> %.4f, %d vessels%s",
            plan.plan_id,
            reason,
            result.start_objective,
            result.objective,
            len(online),
            " (dry run, nothing uploaded)" if dry_run else "",
        )
        if dry_run:
            return plan
        with self._lock:
            self._plan = plan
            self._replans += 1
            # Measure drift against the new plan at once: it sets the new plan's floor, also if
            # no new estimate comes for a while.
            self._dirty = True
        self._last_gap = None
        self._last_check = -np.inf
        self._dispatch(plan, check_held=False)
        self._publish_plan(plan)
        return plan

    def _solve(
        self,
        estimates: list[TargetEstimate],
        vessels: np.ndarray,
        speeds: np.ndarray,
        depth: np.ndarray,
        weights: np.ndarray,
        now: float,
        *,
        lead_s: float,
    ) -> tuple[FormationResult, np.ndarray]:
        """The global plan for the targets where they will be ``lead_s`` after the vessels
        arrive."""
        targets = predict_positions(estimates, now)
        result = solve(self.config.planner, self._noise, vessels, targets, depth, weights=weights)
        if self.config.policy.predict_arrival and targets_move(estimates):
            arrival = arrival_time(now, vessels, result.slots, speeds)
            targets = predict_positions(estimates, arrival + lead_s)
            result = solve(
                self.config.planner, self._noise, vessels, targets, depth, weights=weights
            )
        return result, targets

    def _dispatch(self, plan: FormationPlan, *, check_held: bool) -> None:
        planner = self.config.planner
        for slot in plan.slots:
            items = slot_mission(
                slot.lat,
                slot.lon,
                acceptance_radius_m=planner.acceptance_radius,
                loiter_radius_m=planner.loiter_radius,
            )
            self._workers[slot.vessel].assign(plan.plan_id, items, check_held=check_held)
