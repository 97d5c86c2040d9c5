"""The planner daemon's loop: latest state, replan policy, dispatch, status. No sockets here.

:class:`PlannerDaemon` is fed raw estimate payloads (``ingest_estimate``, from any thread), reads
its vessels through :class:`~mission_planner.service.vessels.VesselPort` objects, decides on one
loop thread when to replan, and hands each vessel's mission to that vessel's
:class:`~mission_planner.service.worker.VesselWorker`, which uploads it, starts it, retries with
backoff, and uploads it again if the vessel stops holding it. The zenoh adapter (service/node.py)
only moves bytes between the bus and this object.

In horizon mode (``[planner] mode = "horizon"``) each plan is every vessel's path over the next
``horizon_s`` (mission_planner.plan.solve_horizon, warm-started from the plan before), made
every ``period_s`` of the estimates' time base, when the online vessels change, and when the
operator asks; one vessel is enough. With ``execution = "guided"`` each vessel's
:class:`~mission_planner.service.guided.GuidedWorker` drives it along its path in GUIDED; with
``"mission"`` its VesselWorker uploads the path as waypoints with their speeds
(mission_planner.plan.mission_items). A restarted daemon plans afresh (a path of minutes ago is
stale).

Each turn of the loop takes one :class:`LoopSnapshot` (the online vessels, their positions, the
fresh estimates, the targets without one, the estimates' time) and decides and plans from it
alone.

Threads (docs/design.md, "The daemon's threads"): the loop thread (policy and planning), one
worker per vessel (blocking MAVLink transfers), and whoever calls ``ingest_estimate``, ``status``
or ``request_replan``. Shared state is guarded by one lock that is never held while calling a
vessel, the plan log's writer, or a callback. Every thread is named in ``health``
(service/health.py): a fault is counted and the thread goes on; a thread that dies is reported to
its ``on_death``.

Valid estimates pass the EstimateGate (service/ingest.py: future, uncertain, jump, stale,
restarted) before the planner uses them; operator requests pass a RateLimiter, all but a hold
(it only ever stops the fleet); rejected input is counted by a RejectionCounter
(service/rejections.py). While paused (an operator's pause or hold) the loop neither re-plans nor
uploads; the workers start no transfer.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import re
import socket
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from mission_planner.formation import FormationError, SolveStoppedError, crlb_rmse, evaluate
from mission_planner.plan import (
    crowded_slots,
    formation_plan,
    horizon_formation_plan,
    mirror_ambiguous_targets,
    mission_items,
    objective_options,
    solve_horizon,
)
from mission_planner.service.config import PlannerConfig
from mission_planner.service.guided import GuidedPort, GuidedWorker, guided_state, path_position
from mission_planner.service.health import ThreadHealth
from mission_planner.service.ingest import EstimateGate, RateLimiter, Verdict
from mission_planner.service.planlog import PlanLog
from mission_planner.service.policy import (
    PolicyState,
    decide,
    plan_drift,
    predict_positions,
    replan,
)
from mission_planner.service.rejections import RejectionCounter
from mission_planner.service.vessels import VesselError, VesselPort, VesselSnapshot
from mission_planner.service.worker import VesselWorker, mission_state, path_mission_state
from protocol import keys
from protocol.geo import geodetic2enu
from protocol.messages import (
    ControlReply,
    DecodeError,
    EstimateCounts,
    FormationPlan,
    PlannerStatus,
    ReplanError,
    ReplanRequest,
    SimClock,
    TargetEstimate,
    TargetStatus,
    VesselPath,
    VesselStatus,
    decode,
)
from protocol.vocabulary import LinkState

__all__ = ["LoopSnapshot", "PlannerDaemon"]

log = logging.getLogger("auvloc.planner")

_SIM_CLOCK_FRESH_S = 30.0  # a simulator clock heard this recently is the estimates' time base
_SIM_RATE_BASELINE_S = 1.0  # the simulator's pace is measured over at least this (our clock)
_NOW_INTERVAL_S = 1.0  # between measurements of F and the CRLB at the present positions
_COMMIT_WITHIN_S = 120.0  # s: a dry run older (wall or estimates' time) is not committed
_SAME_PLACE_M = 1.0  # a logged slot's WGS84 and ENU this close: the plan is around our datum

Position = tuple[float, float]


@dataclass(frozen=True)
class LoopSnapshot:
    """What one turn of the loop knows, taken at once: it decides and plans from this alone.

    ``online``: the vessels online with a position, in configuration order; ``positions``: their
    ENU positions (m); ``headings``: the headings they report (degrees from north); ``fresh``:
    each target's latest estimate not older than the policy's ``estimate_timeout_s``;
    ``missing``: the configured targets without one; ``now``: the newest fresh estimate's time
    (the estimates' time base; 0 without any); ``unheard``: the vessels without a HEARTBEAT yet.
    """

    online: tuple[str, ...]
    positions: Mapping[str, Position]
    fresh: Mapping[str, TargetEstimate]
    missing: tuple[str, ...]
    now: float
    headings: Mapping[str, float] = field(default_factory=dict)
    unheard: tuple[str, ...] = ()

    def estimates(self, target_ids: list[str]) -> list[TargetEstimate]:
        """The fresh estimates of ``target_ids``, in that order (every one must be fresh)."""
        return [self.fresh[target] for target in target_ids]

    def vessel_positions(self, vessel_ids: list[str] | tuple[str, ...]) -> np.ndarray:
        """The ENU positions (m, shape (n, 2)) of ``vessel_ids``, in that order."""
        return np.array([self.positions[vessel_id] for vessel_id in vessel_ids], dtype=float)

    def online_positions(self) -> dict[str, Position]:
        """The ENU positions (m) of the online vessels, by id, in configuration order."""
        return {vessel_id: self.positions[vessel_id] for vessel_id in self.online}


@dataclass
class _Replan:
    request: ReplanRequest
    answer: Future = field(default_factory=Future)


def _overtaken(*, stopping: bool, paused: bool, restarted: bool) -> tuple[str, str] | None:
    """What overtook a plan while it was being made, as (the plan log's word, the log's
    sentence), or None: it may be carried out."""
    if stopping:
        return "shutting down", "the planner was shutting down"
    if paused:
        return "paused", "planning was paused"
    if restarted:
        return "clock restarted", "the simulator's clock restarted"
    return None


class PlannerDaemon:
    """The planner (see the module docstring)."""

    def __init__(
        self,
        config: PlannerConfig,
        ports: Mapping[str, VesselPort],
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
        self._sim_rate = 1.0  # sim seconds per second of ours, over _SIM_RATE_BASELINE_S
        self._rate_anchor: tuple[float, float] | None = None  # the sample it is measured from
        self._clock_restarts = 0  # how often the simulator's clock went back: its time bases
        self._operator_limit = RateLimiter(limits.operator_requests_per_minute, clock())
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._estimates: dict[str, tuple[TargetEstimate, float]] = {}
        self._plan: FormationPlan | None = None
        self._policy_state = PolicyState()
        self._policy_word: str | None = None  # the policy's last decision, as status shows it
        self._link_problems: set[str] = set()  # the vessels whose link problem was logged
        # each vessel's mission state in the last status made while its link was online
        self._heard_missions: dict[str, str] = {}
        self._logged_wait: str | None = None  # what the policy waits for, as last logged
        self._last_gap: float | None = None
        self._last_check = -np.inf
        self._dirty = True
        self._replans = 0
        self._requests: queue.SimpleQueue[_Replan] = queue.SimpleQueue()
        self._paused = False
        self._held = False
        self._dry_run: tuple[FormationPlan, float] | None = None  # the latest, and when
        self._committed: tuple[str, str] | None = None  # the last dry run committed, its plan
        self._now: tuple[float | None, dict[str, float | None]] = (None, {})
        self._now_at = -np.inf
        self._horizon = config.planner.mode == "horizon"
        # Horizon mode, in the estimates' time base: when the current plan was asked for, and how
        # late the last plan reached the vessels after it (its solve, the loop): a plan is made
        # for that much later, from where each vessel will be by then.
        self._planned_from = -np.inf
        self._path_lead_s = 0.0
        self._guided = self._horizon and config.planner.horizon.execution == "guided"
        # Horizon mode plans for any number of vessels: one is enough.
        self._policy = (
            config.policy.model_copy(
                update={"min_online_vessels": min(config.policy.min_online_vessels, len(ports))}
            )
            if self._horizon
            else config.policy
        )
        self._workers: dict[str, VesselWorker | GuidedWorker] = {
            vessel_id: self._worker(port) for vessel_id, port in ports.items()
        }
        self._thread = self.health.thread("planner-loop", self._loop)
        self._started_at = clock()
        self._started_wall_s = wall_clock()  # comparable with another process's: who came first

    def _worker(self, port: VesselPort) -> VesselWorker | GuidedWorker:
        execution = self.config.execution
        if self._guided:
            return GuidedWorker(
                cast(GuidedPort, port),
                self._planlog,
                self._datum,
                clock=lambda: self._reference_time(self._clock()),
                max_speed=self._speeds[port.vessel_id],
                command_timeout_s=execution.upload_timeout_s,
                retries=execution.retries,
                backoff_initial_s=execution.backoff_initial_s,
                backoff_max_s=execution.backoff_max_s,
                on_change=self._wake.set,
                health=self.health,
            )
        return VesselWorker(
            port,
            self._planlog,
            upload_timeout_s=execution.upload_timeout_s,
            retries=execution.retries,
            backoff_initial_s=execution.backoff_initial_s,
            backoff_max_s=execution.backoff_max_s,
            auto_start=execution.auto_start,
            verify_interval_s=execution.verify_interval_s,
            on_change=self._wake.set,
            health=self.health,
        )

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
            anchor = self._rate_anchor
            if anchor is None or clock.time < anchor[0]:  # the first sample, or a restart
                self._rate_anchor, self._sim_rate = (clock.time, heard), 1.0
                # a period counted in the old time base would wait until the new one passed it
                self._planned_from = -np.inf
                if anchor is not None:
                    self._clock_restarts += 1
            elif heard - anchor[1] >= _SIM_RATE_BASELINE_S:
                # Over a second or more: samples arrive in bursts, and two of one burst would
                # make the pace of a simulator at 20x look like 1000x.
                self._sim_rate = max(1.0, (clock.time - anchor[0]) / (heard - anchor[1]))
                self._rate_anchor = (clock.time, heard)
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
        """Resume the last logged plan (missions the vessels hold are not sent again; in horizon
        mode none: it plans afresh), start the workers and the loop."""
        last = None if self._horizon else self._planlog.last_plan()
        stale = None if last is None else self._not_for_us(last)
        if last is not None and stale is not None:
            log.warning("not resuming plan %s from the plan log: %s", last.plan_id, stale)
            last = None
        if last is not None:
            log.info("resuming plan %s (%s)", last.plan_id, last.reason)
            with self._lock:
                self._plan = last
            self._dispatch(last, check_held=True)
        for worker in self._workers.values():
            worker.start()
        self._started_at = self._clock()
        self._thread.start()

    def _not_for_us(self, plan: FormationPlan) -> str | None:
        """Why a logged ``plan`` is not one for this config (other vessels, other targets,
        another datum, the other mode), or None: a plan log kept across a change of config must
        not send the fleet to a formation for targets it no longer tracks."""
        if plan.mode != "static":  # a horizon plan's slots: where old paths ended, long ago
            return f"it is a {plan.mode} plan, and this config plans static formations"
        vessels = {vessel.id for vessel in self.config.vessels}
        others = sorted({slot.vessel for slot in plan.slots} - vessels)
        if others:
            return f"it places vessels {', '.join(others)}, which the config does not have"
        targets = sorted(target.id for target in plan.targets)
        if targets != sorted(target.id for target in self.config.targets):
            return f"it was made for targets {', '.join(targets)}, not the config's"
        for slot in plan.slots:
            east, north = geodetic2enu(slot.lat, slot.lon, self._datum)
            if math.hypot(float(east) - slot.east, float(north) - slot.north) > _SAME_PLACE_M:
                return "it was made around another datum"
        return None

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
            if pending.answer.set_running_or_notify_cancel():
                pending.answer.set_result(ReplanError(error="the planner is shutting down"))

    # Operator ----------------------------------------------------------------------------------

    def request_replan(
        self, request: ReplanRequest, timeout_s: float = 10.0
    ) -> FormationPlan | ReplanError:
        """Ask the loop to replan now; the new plan, or why there is none."""
        if self._stop.is_set():
            return ReplanError(error="the planner is shutting down")
        refused = self._rate_limited("replan", request.reason)
        if refused is not None:
            return refused
        pending = _Replan(request)
        self._requests.put(pending)
        self._wake.set()
        try:
            return pending.answer.result(timeout_s)
        except FutureTimeout:
            if pending.answer.cancel():  # the loop has not taken it: it never will
                return ReplanError(error=f"no plan within {timeout_s:g} s; nothing was changed")
            return ReplanError(
                error=f"no plan within {timeout_s:g} s; the replan had begun and goes on "
                "(status shows its plan)"
            )

    def _rate_limited(self, what: str, reason: str) -> ReplanError | None:
        """None if an operator's request may go ahead, else the refusal (counted)."""
        with self._lock:
            allowed = self._operator_limit.allow(self._clock())
            wait_s = self._operator_limit.wait_s()
        if allowed:
            return None
        limit = self.config.limits.operator_requests_per_minute
        self.rejected.reject("rate_limited", f"{what} ({reason})")
        # A token bucket: "at most N a minute" would promise a cap it does not keep (2 N can
        # come in the first minute of a quiet daemon).
        return ReplanError(
            error=f"rate limited: {limit} operator requests at once, then one every "
            f"{60.0 / limit:.3g} s; the next in {math.ceil(wait_s)} s"  # 0.3 s is not "0 s"
        )

    def pause(self, reason: str) -> ControlReply | ReplanError:
        """Stop re-planning and uploading (a transfer in flight is finished); every vessel keeps
        the mission it has."""
        refused = self._rate_limited("pause", reason)
        if refused is not None:
            return refused
        self._set_paused(True)
        log.info("planning paused (%s)", reason)
        return ControlReply(paused=True)

    def resume(self, reason: str) -> ControlReply | ReplanError:
        """Plan and upload again; after a hold, every vessel is started on its mission again."""
        refused = self._rate_limited("resume", reason)
        if refused is not None:
            return refused
        with self._lock:
            held, self._held = self._held, False
        if held:
            for worker in self._workers.values():
                worker.restart()
        self._set_paused(False)
        log.info("planning resumed (%s)%s", reason, "; missions started again" if held else "")
        self._wake.set()
        return ControlReply(paused=False)

    def hold(self, reason: str) -> ControlReply:
        """Pause, and switch every vessel to HOLD (it stops where it is, keeping its mission);
        each vessel's result. Never rate-limited; a vessel whose link is lost is not waited for."""
        with self._lock:
            self._held = True
        self._set_paused(True)
        timeout_s = self.config.execution.upload_timeout_s

        def hold_one(vessel_id: str) -> str:
            link = self._ports[vessel_id].snapshot().link
            if link in (LinkState.LOST, LinkState.UNKNOWN):
                return f"not reachable (link {link.value})"
            try:
                self._workers[vessel_id].hold(timeout_s=timeout_s)
            except VesselError as exc:
                return str(exc)
            return "ok"

        with ThreadPoolExecutor(max_workers=len(self._ports), thread_name_prefix="hold") as pool:
            results = dict(zip(self._ports, pool.map(hold_one, self._ports), strict=True))
        log.warning(
            "hold (%s): %s; planning paused until resume",
            reason,
            ", ".join(f"{vessel} {result}" for vessel, result in results.items()),
        )
        return ControlReply(paused=True, vessels=results)

    def _set_paused(self, paused: bool) -> None:
        with self._lock:
            self._paused = paused
        for worker in self._workers.values():
            worker.set_paused(paused)

    def status(self) -> PlannerStatus:
        """Everything `mission-planner status` shows."""
        now = self._clock()
        snapshots = {vessel_id: port.snapshot() for vessel_id, port in self._ports.items()}
        with self._lock:
            plan = self._plan
            estimates = dict(self._estimates)
            counts = dict(self._counts)
            paused = self._paused
            objective_now, bounds_now = self._now
            policy_word = self._policy_word
        state = "paused" if paused else "planning" if plan is not None else "waiting"
        slots = {} if plan is None else {slot.vessel: slot for slot in plan.slots}
        paths = {} if plan is None or plan.paths is None else {p.vessel: p for p in plan.paths}
        bounds = {} if plan is None else {target.id: target.crlb_rmse for target in plan.targets}
        reference = self._reference_time(now)
        vessels = []
        for vessel_id, snapshot in snapshots.items():
            east, north = self._enu(snapshot)
            slot = slots.get(vessel_id)
            distance = None
            if slot is not None and east is not None and north is not None:
                distance = float(np.hypot(slot.east - east, slot.north - north))
            path = paths.get(vessel_id)
            scheduled = None
            off_path = None
            if path is not None and plan is not None:
                scheduled = path_position(path, reference - plan.time)
                if east is not None and north is not None:
                    off_path = float(np.hypot(scheduled[0] - east, scheduled[1] - north))
            target_east, target_north = None, None
            if snapshot.target_lat is not None and snapshot.target_lon is not None:
                target = geodetic2enu(snapshot.target_lat, snapshot.target_lon, self._datum)
                target_east, target_north = float(target[0]), float(target[1])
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
                    path_east=None if scheduled is None else scheduled[0],
                    path_north=None if scheduled is None else scheduled[1],
                    off_path_m=off_path,
                    target_east=target_east,
                    target_north=target_north,
                    mission=self._mission(
                        vessel_id,
                        snapshot,
                        None if slot is None or plan is None else plan.plan_id,
                        distance,
                    ),
                    last_error=self._workers[vessel_id].last_error or snapshot.link_problem,
                    rejected_frames=snapshot.rejected_frames,
                    heading=snapshot.heading_deg,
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
                    crlb_rmse_now=bounds_now.get(target_id),
                )
            )
        area = self.config.planner.area
        return PlannerStatus(
            time=self._wall_clock(),
            state=state,
            mode=self.config.planner.mode,
            paused=paused,
            objective_now=objective_now,
            policy=policy_word,
            datum=(self._datum.lat, self._datum.lon),
            area=None if area is None else [(float(e), float(n)) for e, n in area],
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
            started_at=self._started_wall_s,
        )

    def _mission(
        self,
        vessel_id: str,
        snapshot: VesselSnapshot,
        plan_id: str | None,
        distance_m: float | None,
    ) -> str:
        """The ``mission`` field of a vessel's status, as its mode of execution has it; of a
        vessel whose link is lost, its state in the last status while it was online, marked so
        (not the worker's since, ``waiting for link``, nor one judged against a plan made
        without it, ``started``: the boat said neither)."""
        if snapshot.link == LinkState.LOST:
            return f"last heard: {self._heard_missions.get(vessel_id, 'unknown')}"
        worker = self._workers[vessel_id]
        if isinstance(worker, GuidedWorker):
            state = guided_state(worker, snapshot, plan_id)
        elif self._horizon:
            state = path_mission_state(worker, snapshot, plan_id)
        else:
            state = mission_state(
                worker, snapshot, plan_id, distance_m, self._station_radius_m[vessel_id]
            )
        if snapshot.link == LinkState.ONLINE:
            self._heard_missions[vessel_id] = state
        return state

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

    def _log_wait(self, word: str, *, replanning: bool) -> None:
        """Log what the policy waits for when that changes, and the end of a wait that no plan
        ends (whose own line says why): the simulator stopped, every vessel lost, and nothing
        in the log until a plan after they came back; back with the missions they held, nothing
        at all."""
        kind = re.split(r" of |:", word)[0] if word.startswith("waiting") else None
        if kind is not None and kind != self._logged_wait:
            log.info("not replanning: %s", word)
        elif kind is None and self._logged_wait is not None and not replanning:
            log.info("no longer %s: %s", self._logged_wait, word)
        self._logged_wait = kind

    def _warn_of_link_problem(self, vessel: VesselSnapshot) -> None:
        """Log a vessel's link problem once, when it is first seen (a wrong signing key leaves a
        vessel that is never heard: no operation fails to say why)."""
        if vessel.link_problem is None:
            self._link_problems.discard(vessel.vessel)
        elif vessel.vessel not in self._link_problems:
            self._link_problems.add(vessel.vessel)
            log.warning("%s: %s", vessel.vessel, vessel.link_problem)

    def _snapshot(self, wall: float) -> LoopSnapshot:
        """What the loop knows at ``wall`` (our clock; see :class:`LoopSnapshot`)."""
        positions: dict[str, Position] = {}
        headings: dict[str, float] = {}
        online = []
        unheard = []
        for vessel_id, port in self._ports.items():
            vessel = port.snapshot()
            self._warn_of_link_problem(vessel)
            if vessel.link == LinkState.UNKNOWN:
                unheard.append(vessel_id)
            east, north = self._enu(vessel)
            if east is None or north is None:
                continue
            positions[vessel_id] = (east, north)
            if vessel.heading_deg is not None:
                headings[vessel_id] = vessel.heading_deg
            if vessel.link == LinkState.ONLINE:
                online.append(vessel_id)
        timeout_s = self.config.policy.estimate_timeout_s
        with self._lock:
            fresh = {
                target: estimate
                for target, (estimate, received) in self._estimates.items()
                if wall - received <= timeout_s
            }
        return LoopSnapshot(
            online=tuple(online),
            positions=positions,
            fresh=fresh,
            missing=tuple(target for target in self._target_ids if target not in fresh),
            now=max((e.time for e in fresh.values()), default=0.0),
            headings=headings,
            unheard=tuple(unheard),
        )

    def step(self) -> None:
        """One turn of the loop: answer operator requests, measure F at the present positions
        (once a second), and unless paused apply the replan policy."""
        policy = self.config.policy
        wall = self._clock()
        view = self._snapshot(wall)
        with self._lock:
            plan = self._plan
            dirty = self._dirty

        while True:
            try:
                pending = self._requests.get_nowait()
            except queue.Empty:
                break
            if not pending.answer.set_running_or_notify_cancel():
                continue  # its asker was told there was no plan
            pending.answer.set_result(self._operator_replan(pending.request, view))
            plan = self._plan

        if wall - self._now_at >= _NOW_INTERVAL_S:
            self._now_at = wall
            self._measure_now(view)
        with self._lock:
            paused = self._paused
        if paused:
            return

        if (
            not self._horizon
            and plan is not None
            and not view.missing
            and dirty
            and wall - self._last_check >= policy.check_interval_s
        ):
            with self._lock:
                self._dirty = False
            self._last_check = wall
            self._last_gap = self._drift(plan, view)
        decision = decide(
            now=view.now,
            policy=self._policy,
            state=self._policy_state,
            missing_targets=list(view.missing),
            online=list(view.online),
            planned=None if plan is None else [slot.vessel for slot in plan.slots],
            gap=self._last_gap,
            plan_id=None if plan is None else plan.plan_id,
            configured=len(self._ports),
            waited_s=wall - self._started_at,
            unheard=list(view.unheard),
        )
        self._policy_state = decision.state
        reason = decision.reason if decision.replan else None
        word = decision.reason
        if reason is None and self._horizon and plan is not None and not view.missing:
            next_path_s = self.config.planner.horizon.period_s - (
                self._reference_time(wall) - self._planned_from
            )
            if next_path_s <= 0.0:
                reason = word = "period"
            elif word == "holding":
                word = f"holding; the next path in {next_path_s:.0f} s"
        with self._lock:
            self._policy_word = word
        self._log_wait(word, replanning=reason is not None)
        if reason is not None:
            self._replan_now(
                reason, view, dry_run=False, from_plan=plan if decision.drift else None
            )

    def _operator_replan(
        self, request: ReplanRequest, view: LoopSnapshot
    ) -> FormationPlan | ReplanError:
        """An operator's replan: a dry run (also while paused), a new plan, or the commit of the
        latest dry run as it was shown."""
        with self._lock:
            paused = self._paused
        if paused and not request.dry_run:
            return ReplanError(error="planning is paused (resume first)")
        reason = f"operator: {request.reason}"
        if request.commit is None:
            answer = self._replan_now(reason, view, dry_run=request.dry_run)
            if request.dry_run and isinstance(answer, FormationPlan):
                self._dry_run = (answer, self._clock())
            return answer
        shown = self._dry_run
        if self._committed is not None and self._committed[0] == request.commit:
            return ReplanError(
                error=f"{request.commit} was committed already, as plan {self._committed[1]}"
            )
        if shown is None or shown[0].plan_id != request.commit:
            return ReplanError(error=f"{request.commit} is not the latest dry run: preview again")
        dry, shown_at = shown
        # In the estimates' time too: at --speed 10, 120 s of wall are 20 minutes of the AUVs'
        # travel (a restarted source's clock went back: as old as that).
        age_s = max(self._clock() - shown_at, abs(view.now - dry.time))
        if age_s > _COMMIT_WITHIN_S:
            return ReplanError(error=f"the dry run is {age_s:.0f} s old: preview again")
        gone = [slot.vessel for slot in dry.slots if slot.vessel not in view.online]
        if gone:
            return ReplanError(error=f"{', '.join(gone)} no longer online: preview again")
        plan = dry.model_copy(
            update={
                "plan_id": uuid.uuid4().hex[:12],
                "reason": f"{reason} (dry run {dry.plan_id} committed)",
            }
        )
        executed = self._execute(plan, {"committed_dry_run": dry.plan_id})
        if isinstance(executed, ReplanError):
            return executed
        log.info("plan %s: dry run %s committed by the operator", plan.plan_id, dry.plan_id)
        self._dry_run = None
        self._committed = (dry.plan_id, plan.plan_id)
        return plan

    def _measure_now(self, view: LoopSnapshot) -> None:
        """F and each target's CRLB at the online vessels' present positions, for status."""
        measured: tuple[float | None, dict[str, float | None]] = (None, {})
        estimates = [view.fresh[target] for target in self._target_ids if target in view.fresh]
        if len(view.online) >= 2 and estimates:
            vessels = view.vessel_positions(view.online)
            targets = predict_positions(estimates, view.now)
            depth = np.array([e.depth for e in estimates])
            options = objective_options(self.config.planner)
            objective = evaluate(
                vessels,
                targets,
                depth,
                self._noise,
                weights=np.array([self._weights[e.target] for e in estimates]),
                **options,
            )
            bounds = crlb_rmse(
                vessels,
                targets,
                depth,
                self._noise,
                full_gaussian=options["full_gaussian"],
                max_range=options["max_range"],
            )
            measured = (
                float(objective) if np.isfinite(objective) else None,
                {
                    e.target: float(b) if np.isfinite(b) else None
                    for e, b in zip(estimates, bounds, strict=True)
                },
            )
        with self._lock:
            self._now = measured

    def _drift(self, plan: FormationPlan, view: LoopSnapshot) -> float | None:
        estimates = view.estimates(self._target_ids)
        return plan_drift(
            plan,
            view.online_positions(),
            self._speeds,
            estimates,
            view.now,
            self._noise,
            self.config.planner,
            interval_s=self.config.policy.min_interval_s,
            weights=np.array([self._weights[e.target] for e in estimates]),
            predict_arrival=self.config.policy.predict_arrival,
            reshape_threshold=self.config.policy.replan_threshold,
        )

    def _replan_now(
        self,
        reason: str,
        view: LoopSnapshot,
        *,
        dry_run: bool,
        from_plan: FormationPlan | None = None,
    ) -> FormationPlan | ReplanError:
        """Plan for the online vessels (globally; or, for drift, re-placing ``from_plan``'s
        slots locally), log it, and unless ``dry_run`` make it the plan and dispatch it."""
        if view.missing:
            return ReplanError(error=f"no estimate of {', '.join(view.missing)}")
        online = list(view.online)
        if len(online) < self._policy.min_online_vessels:
            return ReplanError(error=f"only {len(online)} vessel(s) online")
        if self._horizon:
            return self._replan_horizon(reason, view, dry_run=dry_run)
        with self._lock:
            time_base = self._clock_restarts
        now = view.now
        estimates = view.estimates(self._target_ids)
        depth = np.array([e.depth for e in estimates])
        try:
            result, targets = replan(
                from_plan,
                view.online_positions(),
                self._speeds,
                estimates,
                now,
                self._noise,
                self.config.planner,
                self.config.policy,
                weights=np.array([self._weights[e.target] for e in estimates]),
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
        log.info(
            "plan %s (%s): F %.4f -> %.4f, %d vessels%s",
            plan.plan_id,
            reason,
            result.start_objective,
            result.objective,
            len(online),
            " (dry run, nothing uploaded)" if dry_run else "",
        )
        for warning in (
            crowded_slots(plan, self.config.planner.min_separation),
            mirror_ambiguous_targets(plan, result),
        ):
            if warning is not None:
                log.warning("plan %s: %s", plan.plan_id, warning)
        return self._adopt(plan, view, estimates, dry_run=dry_run, time_base=time_base)

    def _replan_horizon(
        self, reason: str, view: LoopSnapshot, *, dry_run: bool
    ) -> FormationPlan | ReplanError:
        """Every online vessel's path over the horizon, warm from the current plan's paths when
        it has the same vessels, made for as much later as the last plan reached the vessels
        late, from where the current plan takes each vessel by then; then as :meth:`_adopt`."""
        with self._lock:
            time_base = self._clock_restarts
        asked_at = self._reference_time(self._clock())
        online = list(view.online)
        estimates = view.estimates(self._target_ids)
        tracker = self.config.tracker
        start_time = asked_at + self._path_lead_s
        starts = view.vessel_positions(online)
        current = self._plan
        if current is not None and current.paths is not None:
            paths = {path.vessel: path for path in current.paths}
            for index, vessel_id in enumerate(online):
                if vessel_id in paths:
                    later = path_position(paths[vessel_id], start_time - current.time)
                    now = path_position(paths[vessel_id], asked_at - current.time)
                    starts[index] += np.subtract(later, now)
        headings = None
        if all(vessel_id in view.headings for vessel_id in online):
            headings = np.array([view.headings[vessel_id] for vessel_id in online])

        try:
            result = solve_horizon(
                self.config.planner,
                self._noise,
                starts,
                estimates,
                start_time,
                # Planned within what they can follow (formation.paths.followable_limits); the
                # config knows no turn rate.
                max_speed=np.array([self._speeds[vessel_id] for vessel_id in online]),
                max_turn_rate=None,
                heading_deg=headings,
                process_noise=tracker.process_noise,
                ping_interval_s=tracker.ping_interval,
                weights=np.array([self._weights[e.target] for e in estimates]),
                previous=current,
                vessel_ids=online,
                # its paths would not be carried out (_execute): no need to wait for them
                should_stop=lambda: self._overtaken_since(time_base) is not None,
            )
        except SolveStoppedError:
            sentence = (self._overtaken_since(time_base) or ("", "the solve was stopped"))[1]
            log.info("replan (%s) given up: %s while the paths were solved", reason, sentence)
            return ReplanError(error=f"{sentence} while the plan was made; nothing was changed")
        except FormationError as exc:
            log.error("replan (%s) failed: %s", reason, exc)
            return ReplanError(error=str(exc))
        if not np.isfinite(result.objective):
            return ReplanError(error="no paths observe every target (Phi = -inf)")
        plan = horizon_formation_plan(
            result,
            datum=self._datum,
            vessel_ids=online,
            target_ids=[e.target for e in estimates],
            depth_m=np.array([e.depth for e in estimates]),
            plan_id=uuid.uuid4().hex[:12],
            time=start_time,
            reason=reason + (" (dry run)" if dry_run else ""),
        )
        log.info(
            "plan %s (%s): Phi %.2f -> %.2f, %d vessels, %s, %d iterations, %.0f ms%s",
            plan.plan_id,
            reason,
            result.start_objective,
            result.objective,
            len(online),
            "warm" if result.warm_started else "cold",
            result.n_iterations,
            1e3 * result.elapsed_s,
            " (dry run, nothing sent)" if dry_run else "",
        )
        adopted = self._adopt(plan, view, estimates, dry_run=dry_run, time_base=time_base)
        if not dry_run and isinstance(adopted, FormationPlan):
            late = self._reference_time(self._clock()) - asked_at
            with self._lock:
                # A restart since the plan was carried out has begun the period again: asked_at,
                # of the old time base, would hold the next plan back until the new one passed it.
                if time_base == self._clock_restarts:
                    self._planned_from = asked_at
                    self._path_lead_s = min(max(late, 0.0), self.config.planner.horizon.step_s)
        return adopted

    def _adopt(
        self,
        plan: FormationPlan,
        view: LoopSnapshot,
        estimates: list[TargetEstimate],
        *,
        dry_run: bool,
        time_base: int,
    ) -> FormationPlan | ReplanError:
        """Log ``plan`` with its inputs and, unless ``dry_run``, carry it out (:meth:`_execute`);
        ``time_base``: the simulator's clock restarts counted when it was asked for."""
        vessel_ids = [slot.vessel for slot in plan.slots]
        inputs = {
            "estimates": [e.model_dump(mode="json", by_alias=True) for e in estimates],
            "vessels": {vessel_id: list(view.positions[vessel_id]) for vessel_id in vessel_ids},
            "dry_run": dry_run,
        }
        if dry_run:
            self._planlog.record_plan(
                plan, inputs, executed=False, dry_runs_kept=self.config.log.dry_runs_kept
            )
            return plan
        return self._execute(plan, inputs, time_base=time_base)

    def _overtaken_since(self, time_base: int | None) -> tuple[str, str] | None:
        """What overtook a plan asked for at ``time_base`` (the clock's restarts then; None: no
        matter), as :func:`_overtaken` says it, or None."""
        return _overtaken(
            stopping=self._stop.is_set(),
            paused=self._paused,
            restarted=time_base is not None and time_base != self._clock_restarts,
        )

    def _execute(
        self, plan: FormationPlan, inputs: dict[str, object], *, time_base: int | None = None
    ) -> FormationPlan | ReplanError:
        """Make ``plan`` the plan, log it as executed, dispatch it to the vessels and publish it;
        unless, while it was being made (a horizon solve takes seconds), planning was paused, the
        planner began to shut down, or the simulator's clock restarted (``time_base``, its
        restarts when the plan was asked for: a plan of the old time base and its estimates):
        then it is logged as not carried out, and nothing changes (a restart of the planner
        resumes the plan before it)."""
        with self._lock:
            overtaken = self._overtaken_since(time_base)
            if overtaken is None:
                # logged before anyone sees it as the plan (status), as no pause can overtake it
                self._planlog.record_plan(plan, inputs, dry_runs_kept=self.config.log.dry_runs_kept)
                previous, self._plan = self._plan, plan
                self._replans += 1
                # Measure drift against the new plan at once: it sets the new plan's floor, also
                # if no new estimate comes for a while.
                self._dirty = True
        if overtaken is not None:
            meanwhile, sentence = overtaken
            self._planlog.record_plan(
                plan.model_copy(
                    update={"reason": f"{plan.reason} ({meanwhile} meanwhile: not carried out)"}
                ),
                inputs,
                executed=False,
                dry_runs_kept=self.config.log.dry_runs_kept,
            )
            log.warning(
                "plan %s (%s) not carried out: %s while it was made",
                plan.plan_id,
                plan.reason,
                sentence,
            )
            return ReplanError(error=f"{sentence} while the plan was made; nothing was changed")
        self._last_gap = None
        self._last_check = -np.inf
        self._dispatch(plan, check_held=False, previous=previous)
        self._publish_plan(plan)
        return plan

    def _dispatch(
        self, plan: FormationPlan, *, check_held: bool, previous: FormationPlan | None = None
    ) -> None:
        planner = self.config.planner
        paths: dict[str, VesselPath] = {path.vessel: path for path in plan.paths or []}
        followed = {path.vessel for path in (previous.paths or [])} if previous else set()
        # A vessel someone took out of GUIDED is taken back by the operator's replan, or when it
        # joins the plan, never by the plan of every period.
        routine = plan.reason == "period" or plan.reason.startswith("fleet changed")
        for vessel_id, worker in self._workers.items():
            if isinstance(worker, GuidedWorker):
                if vessel_id in paths:
                    take_over = not routine or vessel_id not in followed
                    worker.assign(plan.plan_id, paths[vessel_id], plan.time, take_over=take_over)
                else:
                    worker.release()
            elif vessel_id in (slot.vessel for slot in plan.slots):
                items = mission_items(
                    plan,
                    vessel_id,
                    acceptance_radius_m=planner.acceptance_radius,
                    loiter_radius_m=planner.loiter_radius,
                )
                worker.assign(plan.plan_id, items, check_held=check_held)
