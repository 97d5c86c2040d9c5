"""The policy study: Monte Carlo runs of whole fleets, each moved by a planning policy.

The paper's Section 5 holds the vessels still; here they move as a policy commands, after AUVs
that move as the scenario says (constant velocity or waypoints), and every run pings, tracks and
re-plans as the closed loop does:

- every ``[sim] ping_interval`` each vessel ranges every target (:func:`sim.acoustics.ping`: travel
  time, the noise model, dropouts, outliers, modem range), each range applied at its arrival time
  to that run's EKF of the target (:func:`sim.ekf.predict`, :func:`sim.ekf.range_update`), in
  time order;
- a filter starts from the multilateration of its first ranges (a :class:`sim.ekf.BatchedRangeEkf`
  buffers them: until its fleet's first plan a run's vessels are where every run's are), or from
  the AUV's launch fix with ``[ekf] launch_std`` (:func:`sim.tracking.launch_state`);
- once every target of a run has an estimate, the planner decides for that run, through the
  stateless solve service (``solve``: a SolveRequest of one case per run in, a SolveReply out):
  ``static``, the daemon's first plan, held; ``replan``, a step of the daemon's static mode at
  every ping (its drift, hysteresis and minimum interval, and its re-placements: ``[policy]``);
  ``horizon``, each vessel's path over ``[planner.horizon]``, re-planned every ``period_s``,
  warm-started from the previous plan;
- between pings the hulls move in ticks of at most :data:`sim.world.MAX_TICK_S` under the
  simulator's vessel model (:func:`sim.vessel.steer`, :func:`sim.vessel.step`: speed,
  acceleration and turn limits, the water current): to a slot at WP_SPEED (the vessel's
  ``max_speed``) and then keeping station within its ``loiter_radius``, as a Rover mission of a
  waypoint and a loiter does; along a path by chasing the point the path reaches
  :data:`GUIDED_LOOKAHEAD_S` ahead, at the speed that keeps that lead (a position target
  streamed in GUIDED).

Runs are arrays (no Python loop over runs per ping): R runs x n vessels x m targets. Every policy
sees the same random draws (common random numbers).

The bound beside the errors is the posterior CRLB (Tichavsky et al. 1998) of the filter's own
motion model along each run's true target track and vessel positions, for the ranges heard, from
the filters' start information (the first round's, or the launch fix), with the velocity prior.

An estimate is *unobservable* when every range of its run came from one point (one vessel that
never moved): the ranges then fix the target's distance from that point and nothing of its
bearing, and its error measures only the start's luck; the study reports no number for it.

References
----------
docs/math.md, "The EKF", "The posterior CRLB"; docs/design.md, "The solve service".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import ValidationError

from protocol.messages import (
    FormationPlan,
    PolicyMemory,
    SolveCase,
    SolveOutcome,
    SolveReply,
    SolveRequest,
    SolveVessel,
    TargetEstimate,
)
from protocol.noise import NoiseModel, range_std
from protocol.scenario import Scenario
from sim import acoustics, targets, vessel
from sim.ekf import (
    BatchedRangeEkf,
    RefusalStreak,
    can_multilaterate,
    predict,
    range_jacobian,
    range_update,
    reinitialise,
)
from sim.tracking import launch_state
from sim.world import MAX_TICK_S

__all__ = [
    "GUIDED_LOOKAHEAD_S",
    "POLICIES",
    "PolicyStats",
    "PolicyStudy",
    "PosteriorBound",
    "Solve",
    "run_policy",
]

PolicyName = Literal["static", "replan", "horizon"]
POLICIES: tuple[PolicyName, ...] = ("static", "replan", "horizon")

GUIDED_LOOKAHEAD_S = 4.0
"""How far ahead along its path (s) the point a vessel chases in GUIDED is: far enough that the
point stays ahead of its stopping distance (v^2 / 2a: 6 m at 2.5 m/s and 0.5 m/s^2)."""

_ONE_POINT_M = 1e-6
"""Vessel positions that all lie within this of each other are one point."""

Solve = Callable[[SolveRequest], SolveReply]
"""How the study reaches the planner: one SolveRequest in, its SolveReply out."""


@dataclass(frozen=True)
class PolicyStudy:
    """A scenario's fleets and AUVs, run ``runs`` times for ``duration_s`` seconds (pings at 0,
    ``ping_interval``, ...) from ``seed``."""

    scenario: Scenario
    runs: int
    duration_s: float
    seed: int
    tracks: targets.TargetTracks = field(init=False)
    channel: acoustics.AcousticChannel = field(init=False)

    def __post_init__(self) -> None:
        if self.runs < 1:
            raise ValueError(f"runs must be >= 1, got {self.runs}")
        acoustics.ping_times(self.duration_s, self.scenario.sim.ping_interval)
        sim = self.scenario.sim
        object.__setattr__(self, "tracks", targets.tracks_from_scenario(self.scenario.targets))
        object.__setattr__(
            self,
            "channel",
            acoustics.AcousticChannel(
                noise=self.scenario.noise.model(),
                sound_speed_m_s=sim.sound_speed,
                max_range_m=self.scenario.planner.max_range,
                dropout=sim.dropout,
                outlier_probability=sim.outlier_probability,
                outlier_std_m=sim.outlier_std,
            ),
        )

    @property
    def times_s(self) -> np.ndarray:
        """The ping times, seconds."""
        return acoustics.ping_times(self.duration_s, self.scenario.sim.ping_interval)

    def generator(self, stream: Literal["noise", "launch"]) -> np.random.Generator:
        """The seeded random stream of the ranges' noise or of the launch fixes: the same for
        every policy."""
        return np.random.default_rng([self.seed, ("noise", "launch").index(stream)])


@dataclass(frozen=True)
class PolicyStats:
    """One policy over all runs. Errors in metres, NaN where undefined (``undefined`` says why).

    ``mean_error``: the position error averaged over runs, targets and time (each filter from its
    start); ``sum_error``: the sum over targets of each target's time-averaged error (mean over
    runs); ``rmse`` and ``pcrlb_rmse``: the RMSE over runs and targets at each ping and its
    posterior CRLB, averaged over the pings; ``final_rmse``, ``final_pcrlb_rmse``: at the last
    ping. ``error_t``, ``rmse_t``, ``pcrlb_t`` (T,) against ``times_s``. ``travel``: metres
    driven per vessel, mean over runs; ``plans``: plans made per run, mean; ``solve_errors``:
    cases the planner could not plan, with the ``last_error``; ``last_reason``: the planner's
    last word on a case (why it held, or planned); ``reinitialised``: how many times a filter
    lost its target and started again (sim.ekf.RefusalStreak), over all runs and targets;
    ``tracks`` (T, n, 2): run 0's vessel positions at the pings.
    """

    name: str
    mean_error: float
    sum_error: float
    rmse: float
    pcrlb_rmse: float
    final_rmse: float
    final_pcrlb_rmse: float
    travel: float
    plans: float
    solve_errors: int
    last_error: str | None
    last_reason: str | None
    started: float
    reinitialised: int
    unobservable_runs: int
    undefined: str | None
    times_s: np.ndarray
    error_t: np.ndarray
    rmse_t: np.ndarray
    pcrlb_t: np.ndarray
    tracks: np.ndarray
    elapsed_s: float
    planner_s: float


@dataclass
class _Commands:
    """What each run's vessels were last told: a slot (static modes) or a path (horizon)."""

    slot_en: np.ndarray  # (R, n, 2), NaN: none
    reached: np.ndarray  # (R, n) bool
    path_en: np.ndarray  # (R, n, K + 1, 2), NaN: none
    path_t_s: np.ndarray  # (R, K + 1): the path's times (sim time)


class _Fleet:
    """R runs of the scenario's n vessels as flat arrays of R * n hulls (sim.vessel)."""

    def __init__(self, scenario: Scenario, runs: int) -> None:
        vessels = scenario.vessels
        self.runs, self.n = runs, len(vessels)
        self.ids = [v.id for v in vessels]

        def tiled(values: list[float]) -> np.ndarray:
            return np.tile(np.array(values, dtype=float), runs)

        self.limits = vessel.VesselLimits(
            max_speed=tiled([v.max_speed for v in vessels]),
            max_accel=tiled([v.max_accel for v in vessels]),
            max_turn_rate=tiled([v.max_turn_rate for v in vessels]),
        )
        self.loiter_radius = tiled([v.loiter_radius for v in vessels])
        self.waypoint_radius = tiled([v.waypoint_radius for v in vessels])
        self.states = vessel.VesselStates(
            east=tiled([v.east for v in vessels]),
            north=tiled([v.north for v in vessels]),
            heading_deg=tiled([v.heading for v in vessels]) % 360.0,
            speed=np.zeros(runs * self.n),
        )
        self.start_en = self.positions().copy()
        self.current_en = (scenario.sim.current_east, scenario.sim.current_north)
        self.travel = np.zeros(runs * self.n)

    def positions(self) -> np.ndarray:
        """(R, n, 2) ENU metres."""
        return np.stack([self.states.east, self.states.north], axis=-1).reshape(
            self.runs, self.n, 2
        )

    def advance(self, commands: _Commands, t_s: float, dt_s: float) -> None:
        """One tick from ``t_s``: guidance from the commands, then the hulls."""
        here = np.stack([self.states.east, self.states.north], axis=-1)
        slot = commands.slot_en.reshape(-1, 2)
        carrot = _carrots(commands, t_s + GUIDED_LOOKAHEAD_S).reshape(-1, 2)
        has_slot = np.isfinite(slot[:, 0])
        has_path = np.isfinite(carrot[:, 0])
        reached = commands.reached.reshape(-1) | (
            has_slot & (np.hypot(*(slot - here).T) <= self.waypoint_radius)
        )
        commands.reached = reached.reshape(self.runs, self.n)
        goal = np.where(has_path[:, None], carrot, np.where(has_slot[:, None], slot, here))
        kind = np.full(here.shape[0], vessel.GuidanceKind.STOP)
        kind[has_slot] = np.where(
            reached[has_slot], vessel.GuidanceKind.LOITER, vessel.GuidanceKind.GOTO_STOP
        )
        kind[has_path] = vessel.GuidanceKind.GOTO
        # On a path: the speed that keeps the chased point GUIDED_LOOKAHEAD_S ahead.
        keep_lead = np.hypot(*(goal - here).T) / GUIDED_LOOKAHEAD_S
        cruise = np.where(
            has_path, np.minimum(keep_lead, self.limits.max_speed), self.limits.max_speed
        )
        heading, speed = vessel.steer(
            here[:, 0],
            here[:, 1],
            self.states.heading_deg,
            kind,
            goal[:, 0],
            goal[:, 1],
            self.loiter_radius,
            cruise,
            self.limits.max_accel,
        )
        self.states = vessel.step(self.states, heading, speed, self.limits, self.current_en, dt_s)
        moved = np.stack([self.states.east, self.states.north], axis=-1) - here
        self.travel += np.hypot(moved[:, 0], moved[:, 1])


def _carrots(commands: _Commands, at_s: float) -> np.ndarray:
    """Where each run's paths are at ``at_s`` (R, n, 2): NaN where there is no path; held at the
    end once the path is done."""
    times = commands.path_t_s  # (R, K + 1), K >= 1
    paths = commands.path_en  # (R, n, K + 1, 2)
    runs = np.arange(times.shape[0])
    at = np.clip(at_s, times[:, 0], times[:, -1])
    # The leg of each run: times[k] <= at < times[k + 1] (the last leg at the end).
    leg = np.clip(np.sum(times <= at[:, None], axis=1) - 1, 0, times.shape[1] - 2)
    start, end = times[runs, leg], times[runs, leg + 1]
    fraction = (at - start) / np.where(end > start, end - start, 1.0)
    first, second = paths[runs, :, leg], paths[runs, :, leg + 1]
    return first + fraction[:, None, None] * (second - first)


class _Tracker:
    """R x m range-only EKFs: each applies a ping cycle's ranges at their arrival times, in order."""

    def __init__(self, study: PolicyStudy, fleet: _Fleet) -> None:
        scenario = study.scenario
        ekf = scenario.ekf
        self.runs, self.m = study.runs, len(scenario.targets)
        self.depth = study.tracks.depth_m
        self.noise = study.channel.noise
        self.q = ekf.process_noise
        self.gate = ekf.gate_probability
        self.x = np.full((self.runs, self.m, 4), np.nan)
        self.P = np.full((self.runs, self.m, 4, 4), np.nan)
        self.time_s = np.zeros((self.runs, self.m))
        self.started = np.zeros((self.runs, self.m), dtype=bool)
        self.lost_after_s = ekf.lost_after_s
        self.initial_velocity_std = ekf.initial_velocity_std
        self._streak = RefusalStreak.none((self.runs, self.m))
        self.reinitialised = np.zeros((self.runs, self.m), dtype=int)
        """How many times each filter lost its target and started again."""
        self._starter: BatchedRangeEkf | None = None
        if ekf.launch_std is not None:
            fix = study.tracks.start_en + ekf.launch_std * study.generator(
                "launch"
            ).standard_normal((self.runs, self.m, 2))
            self.x, self.P = launch_state(fix, ekf.launch_std, ekf.initial_velocity_std)
            self.started[:] = True
        else:
            self._starter = BatchedRangeEkf(
                self.depth,
                self.noise,
                batch_shape=(self.runs, self.m),
                process_noise=ekf.process_noise,
                gate_probability=ekf.gate_probability,
                initial_velocity_std=ekf.initial_velocity_std,
            )
        self._fleet_start = fleet.start_en

    def apply(self, t_s: float, vessels_en: np.ndarray, pings: acoustics.Pings) -> None:
        """One ping cycle sent at ``t_s`` from ``vessels_en`` (R, n, 2): ``pings`` (R, n, m)."""
        ranges = np.where(pings.received, pings.range_m, np.nan)
        arrival = t_s + pings.travel_time_s
        tracking = self.started.copy()
        order = np.argsort(arrival, axis=1)  # each filter's ranges in time order
        for k in range(order.shape[1]):
            pick = order[:, k, :]  # (R, m): the vessel of each filter's k-th range
            at = np.take_along_axis(arrival, pick[:, None, :], axis=1)[:, 0, :]
            heard = np.take_along_axis(ranges, pick[:, None, :], axis=1)[:, 0, :]
            where = np.take_along_axis(vessels_en, pick[..., None], axis=1)  # (R, m, 2)
            at = np.where(tracking, at, self.time_s)
            x, P = predict(self.x, self.P, at - self.time_s, self.q)
            x, P, _, accepted = range_update(
                x,
                P,
                where,
                self.depth,
                np.where(tracking, heard, np.nan),
                self.noise,
                gate_probability=self.gate,
            )
            self.x = np.where(tracking[..., None], x, self.x)
            self.P = np.where(tracking[..., None, None], P, self.P)
            self.time_s = at
            self._streak = self._streak.after(at, tracking & np.isfinite(heard), accepted)
        self._reinitialise(vessels_en, ranges)
        if self._starter is not None:
            self._start(t_s, vessels_en, ranges)

    def _reinitialise(self, vessels_en: np.ndarray, ranges: np.ndarray) -> None:
        """Start the filters that lost their targets again from this cycle's ranges
        (:func:`sim.ekf.reinitialise`): rare, one filter at a time."""
        lost = self._streak.lost(self.time_s, self.lost_after_s)
        for run, target in zip(*np.nonzero(lost), strict=True):
            self.x[run, target], self.P[run, target] = reinitialise(
                self.x[run, target],
                self.P[run, target],
                vessels_en[run],
                ranges[run, :, target],
                float(self.depth[target]),
                self.noise,
                initial_velocity_std=self.initial_velocity_std,
            )
        self._streak = self._streak.ended(lost)
        self.reinitialised += lost

    def _start(self, t_s: float, vessels_en: np.ndarray, ranges: np.ndarray) -> None:
        """Feed the starter; take over the filters it has started. Until a run's first plan its
        vessels are where they started, the same in every run: the starter's one position per
        vessel is right for every filter that waits."""
        assert self._starter is not None
        waiting = ~self.started.all(axis=1)
        first = int(np.flatnonzero(waiting)[0])
        positions = vessels_en[first]
        assert np.allclose(vessels_en[waiting], positions), "a run moved before its first plan"
        for i in range(positions.shape[0]):
            self._starter.update(t_s, positions[i], ranges[:, i, :])
        x, P = self._starter.estimate()
        new = self._starter.started & ~self.started  # from the ranges each filter heard
        if new.any():
            self.x[new], self.P[new] = x[new], P[new]
            self.time_s[new] = t_s
            self.started |= new
        if self.started.all():
            self._starter = None


def _estimates(study: PolicyStudy, tracker: _Tracker, run: int) -> list[TargetEstimate] | None:
    """Run ``run``'s estimates as the simulator publishes them; None until every target has one
    (or when one is out of every message's range: the daemon would refuse it)."""
    if not tracker.started[run].all():
        return None
    try:
        return [
            TargetEstimate(
                target=target_id,
                time=float(tracker.time_s[run, j]),
                east=float(x[0]),
                north=float(x[1]),
                depth=float(study.tracks.depth_m[j]),
                covariance=((P[0, 0], P[0, 1]), (P[1, 0], P[1, 1])),
                ve=float(x[2]),
                vn=float(x[3]),
                velocity_covariance=((P[2, 2], P[2, 3]), (P[3, 2], P[3, 3])),
            )
            for j, (target_id, x, P) in enumerate(
                zip(study.tracks.ids, tracker.x[run], tracker.P[run], strict=True)
            )
        ]
    except ValidationError:
        return None


class PosteriorBound:
    """The posterior CRLB of every run and target, in covariance form (the EKF's update with
    zero innovation along the truth is the recursion's information update), from the filters'
    start (``vessels_en`` (R, n, 2): where the first round of ranges comes from) on; each
    :meth:`update` adds a ping cycle."""

    def __init__(self, study: PolicyStudy, vessels_en: np.ndarray) -> None:
        scenario = study.scenario
        ekf = scenario.ekf
        runs, m = study.runs, len(scenario.targets)
        self.depth = study.tracks.depth_m
        self.noise = study.channel.noise
        self.q = ekf.process_noise
        self.P = np.zeros((runs, m, 4, 4))
        if ekf.launch_std is not None:
            self.P[..., :2, :2] = ekf.launch_std**2 * np.eye(2)
        else:
            self.P[..., :2, :2] = _first_round_covariance(
                vessels_en[0], study.tracks.start_en, self.depth, self.noise
            )
        self.P[..., 2:, 2:] = ekf.initial_velocity_std**2 * np.eye(2)
        self.time_s: float | None = None
        # The first round of ranges is what the multilateration start is made of: counted once.
        self._counted = ekf.launch_std is None

    def update(
        self, t_s: float, truth: np.ndarray, vessels_en: np.ndarray, received: np.ndarray
    ) -> np.ndarray:
        """The bound after the ping cycle at ``t_s``: sqrt(trace) of the position block (R, m).

        ``truth`` (m, 4); ``vessels_en`` (R, n, 2); ``received`` (R, n, m)."""
        if self.time_s is not None:
            truths = np.broadcast_to(truth, self.P.shape[:-1])
            _, self.P = predict(truths, self.P, t_s - self.time_s, self.q)
        if self.time_s is not None or not self._counted:
            for i in range(vessels_en.shape[1]):
                h, _ = range_jacobian(truth, vessels_en[:, i, None, :], self.depth)
                _, self.P, _, _ = range_update(
                    np.broadcast_to(truth, (*self.P.shape[:2], 4)),
                    self.P,
                    vessels_en[:, i, None, :],
                    self.depth,
                    np.where(received[:, i, :], h, np.nan),
                    self.noise,
                    gate_probability=1.0,
                )
        self.time_s = t_s
        return np.sqrt(self.P[..., 0, 0] + self.P[..., 1, 1])


def _first_round_covariance(
    vessels_en: np.ndarray, targets_en: np.ndarray, depth_m: np.ndarray, noise: NoiseModel
) -> np.ndarray:
    """(sum_i H_i' R_i^-1 H_i)^-1 of one range per vessel at each target (m, 2, 2), m^2; NaN
    where the vessels cannot fix it (fewer than 3, or on a line: then no filter starts)."""
    if not can_multilaterate(vessels_en):
        return np.full((len(targets_en), 2, 2), np.nan)
    offset = targets_en[None, :, :] - vessels_en[:, None, :]
    r = np.sqrt(np.sum(offset * offset, axis=-1) + depth_m[None, :] ** 2)
    g = offset / r[..., None]
    information = np.einsum("ij,ijk,ijl->jkl", 1.0 / range_std(r, noise) ** 2, g, g)
    return np.linalg.inv(information)


def _request(
    study: PolicyStudy, kind: Literal["policy", "horizon"], cases: list[SolveCase]
) -> SolveRequest:
    scenario = study.scenario
    return SolveRequest(
        kind=kind,
        datum=scenario.datum,
        noise=scenario.noise,
        planner=scenario.planner,
        policy=scenario.policy,
        process_noise=scenario.ekf.process_noise,
        ping_interval=scenario.sim.ping_interval,
        weights=[t.weight for t in scenario.targets],
        cases=cases,
    )


def _vessels(fleet: _Fleet, run: int, scenario: Scenario) -> list[SolveVessel]:
    positions = fleet.positions()[run]
    headings = fleet.states.heading_deg.reshape(fleet.runs, fleet.n)[run]
    return [
        SolveVessel(
            id=v.id,
            east=float(p[0]),
            north=float(p[1]),
            heading=float(h),
            max_speed=v.max_speed,
            max_turn_rate=v.max_turn_rate,
        )
        for v, p, h in zip(scenario.vessels, positions, headings, strict=True)
    ]


@dataclass
class _Decisions:
    """What the planner has decided for each run so far."""

    plans: list[FormationPlan | None]
    memory: list[PolicyMemory]
    made: np.ndarray  # (R,) plans made
    errors: int = 0
    last_error: str | None = None
    last_reason: str | None = None
    planner_s: float = 0.0


def _due(policy: PolicyName, decisions: _Decisions, now: np.ndarray, period_s: float) -> list[int]:
    """The runs the planner is asked about at this ping (``period_s``: the horizon's re-plan
    period, less half a ping: the estimates' times wander by the sound's travel times)."""
    runs = range(len(decisions.plans))
    if policy == "static":
        return [r for r in runs if decisions.plans[r] is None]
    if policy == "replan":
        return list(runs)
    return [
        r for r in runs if (plan := decisions.plans[r]) is None or now[r] - plan.time >= period_s
    ]


def _apply(
    outcome: SolveOutcome, run: int, decisions: _Decisions, commands: _Commands, fleet: _Fleet
) -> None:
    decisions.memory[run] = outcome.memory
    decisions.last_reason = outcome.reason
    if outcome.error is not None:
        decisions.errors += 1
        decisions.last_error = outcome.error
    plan = outcome.plan
    if not outcome.replanned or plan is None:
        return
    decisions.plans[run] = plan
    decisions.made[run] += 1
    order = {slot.vessel: i for i, slot in enumerate(plan.slots)}
    rows = [order[vessel_id] for vessel_id in fleet.ids]
    if plan.paths is None:
        commands.slot_en[run] = [[plan.slots[i].east, plan.slots[i].north] for i in rows]
        commands.reached[run] = False
        return
    path = {p.vessel: p for p in plan.paths}
    commands.path_en[run] = [[[q.east, q.north] for q in path[v].points] for v in fleet.ids]
    commands.path_t_s[run] = [plan.time + q.t for q in path[fleet.ids[0]].points]


def run_policy(
    study: PolicyStudy,
    policy: PolicyName,
    solve: Solve,
    *,
    on_ping: Callable[[], None] | None = None,
) -> PolicyStats:
    """Every run of ``study`` under ``policy``, the planner reached through ``solve``."""
    clock = time.perf_counter()
    scenario = study.scenario
    runs, n, m = study.runs, len(scenario.vessels), len(scenario.targets)
    times = study.times_s
    ping_s = scenario.sim.ping_interval
    ticks = max(1, math.ceil(ping_s / MAX_TICK_S - 1e-9))
    steps = scenario.planner.horizon.steps
    fleet = _Fleet(scenario, runs)
    tracker = _Tracker(study, fleet)
    bound = PosteriorBound(study, fleet.positions())
    commands = _Commands(
        slot_en=np.full((runs, n, 2), np.nan),
        reached=np.zeros((runs, n), dtype=bool),
        path_en=np.full((runs, n, steps + 1, 2), np.nan),
        path_t_s=np.zeros((runs, steps + 1)),
    )
    decisions = _Decisions([None] * runs, [PolicyMemory() for _ in range(runs)], np.zeros(runs))
    kind: Literal["policy", "horizon"] = "horizon" if policy == "horizon" else "policy"
    period_s = scenario.planner.horizon.period_s - 0.5 * ping_s
    rng = study.generator("noise")
    low = high = fleet.positions()
    error_sum = np.zeros((runs, m))
    error_count = np.zeros((runs, m))
    error_t, rmse_t, pcrlb_t = (np.full(len(times), np.nan) for _ in range(3))
    tracks = np.empty((len(times), n, 2))
    for k, t in enumerate(times):
        truth_en = targets.positions(study.tracks, t)
        velocity = targets.velocities(study.tracks, t)
        here = fleet.positions()
        tracks[k] = here[0]
        low, high = np.minimum(low, here), np.maximum(high, here)
        pings = acoustics.ping(
            here.reshape(-1, 2),
            truth_en,
            velocity,
            study.tracks.depth_m,
            study.channel,
            rng.uniform(size=(runs * n, m, 2)),
            rng.standard_normal((runs * n, m, 2)),
        )
        shaped = acoustics.Pings(
            **{
                name: getattr(pings, name).reshape(runs, n, m)
                for name in pings.__dataclass_fields__
            }
        )
        tracker.apply(t, here, shaped)
        truth = np.concatenate([truth_en, velocity], axis=1)
        pcrlb = bound.update(t, truth, here, shaped.received)
        at = truth_en + velocity * (tracker.time_s - t)[..., None]  # the truth at each estimate
        error = np.hypot(*np.moveaxis(tracker.x[..., :2] - at, -1, 0))
        started = tracker.started
        error_sum += np.where(started, error, 0.0)
        error_count += started
        if started.any():
            error_t[k] = np.mean(error[started])
            rmse_t[k] = np.sqrt(np.mean(error[started] ** 2))
            pcrlb_t[k] = np.sqrt(np.mean(pcrlb[started] ** 2))
        now = np.max(tracker.time_s, axis=1)
        cases, asked = [], []
        for run in _due(policy, decisions, now, period_s):
            estimates = _estimates(study, tracker, run)
            if estimates is None:
                continue
            cases.append(
                SolveCase(
                    time=float(now[run]),
                    estimates=estimates,
                    vessels=_vessels(fleet, run, scenario),
                    plan=decisions.plans[run],
                    memory=decisions.memory[run],
                )
            )
            asked.append(run)
        if cases:
            reply = solve(_request(study, kind, cases))
            decisions.planner_s += reply.elapsed_s
            for run, outcome in zip(asked, reply.outcomes, strict=True):
                _apply(outcome, run, decisions, commands, fleet)
        for tick in range(ticks):
            fleet.advance(commands, t + tick * ping_s / ticks, ping_s / ticks)
        if on_ping is not None:
            on_ping()
    return _stats(
        policy,
        error_sum,
        error_count,
        (times, error_t, rmse_t, pcrlb_t),
        one_point=np.all(high.max(axis=1) - low.min(axis=1) <= _ONE_POINT_M, axis=1),
        fleet=fleet,
        decisions=decisions,
        reinitialised=int(tracker.reinitialised.sum()),
        tracks=tracks,
        elapsed_s=time.perf_counter() - clock,
    )


_UNOBSERVABLE = (
    "unobservable: in {runs} of {total} runs every range came from one point (a vessel that "
    "never moved): they fix a target's distance from it, not its bearing"
)
_NO_FILTER = "no filter started: the ranges never gave one unambiguous fix"


def _stats(
    policy: PolicyName,
    error_sum: np.ndarray,
    error_count: np.ndarray,
    curves: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    *,
    one_point: np.ndarray,
    fleet: _Fleet,
    decisions: _Decisions,
    reinitialised: int,
    tracks: np.ndarray,
    elapsed_s: float,
) -> PolicyStats:
    times, error_t, rmse_t, pcrlb_t = curves
    counted = np.isfinite(rmse_t)
    undefined = None
    if one_point.any():
        undefined = _UNOBSERVABLE.format(runs=int(one_point.sum()), total=len(one_point))
    elif not counted.any():
        undefined = _NO_FILTER

    def defined(value: float) -> float:
        return math.nan if undefined is not None else value

    if undefined is not None:
        error_t, rmse_t, pcrlb_t = (np.full_like(curve, np.nan) for curve in curves[1:])

    per_target = np.divide(
        error_sum.sum(axis=0),
        error_count.sum(axis=0),
        out=np.full(error_sum.shape[1], np.nan),
        where=error_count.sum(axis=0) > 0,
    )
    return PolicyStats(
        name=policy,
        mean_error=defined(float(error_sum.sum() / max(error_count.sum(), 1.0))),
        sum_error=defined(float(per_target.sum())),
        rmse=defined(float(np.mean(rmse_t[counted])) if counted.any() else math.nan),
        pcrlb_rmse=defined(float(np.mean(pcrlb_t[counted])) if counted.any() else math.nan),
        final_rmse=defined(float(rmse_t[-1])),
        final_pcrlb_rmse=defined(float(pcrlb_t[-1])),
        travel=float(np.mean(fleet.travel)),
        plans=float(np.mean(decisions.made)),
        solve_errors=decisions.errors,
        last_error=decisions.last_error,
        last_reason=decisions.last_reason,
        started=float(np.mean(error_count > 0)),
        reinitialised=reinitialised,
        unobservable_runs=int(one_point.sum()),
        undefined=undefined,
        times_s=times,
        error_t=error_t,
        rmse_t=rmse_t,
        pcrlb_t=pcrlb_t,
        tracks=tracks,
        elapsed_s=elapsed_s,
        planner_s=decisions.planner_s,
    )
