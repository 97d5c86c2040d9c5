"""From a scenario (or live estimates) to a formation, a FormationPlan message and mission files.

The thin layer between the pure formation engine and its users (the `plan` command, the planner
daemon, the solve service): it maps the scenario's [planner] table onto
:func:`optimize_formation`'s and :func:`optimize_horizon`'s keywords, turns the results into the
protocol's FormationPlan, and writes one mission file per vessel.
:func:`plan_command_run` is the whole of `mission-planner plan` but the printing (in horizon
mode: the paths, and the static formation's PCRLB over the same horizon beside theirs).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mission_planner.formation import (
    CROWDED_M,
    FormationError,
    FormationResult,
    NoiseModel,
    crowded_pairs,
    optimize_formation,
)
from protocol.geo import Datum, enu2geodetic
from protocol.messages import (
    FormationPlan,
    PathPoint,
    PlanReport,
    SlotAssignment,
    TargetBound,
    TargetEstimate,
    VesselPath,
)
from protocol.scenario import Planner, Scenario, ScenarioError
from protocol.scenarios import load_named_scenario
from protocol.vocabulary import Method, PlanMode

if TYPE_CHECKING:
    from mission_planner.formation import HorizonResult
    from protocol.missions import MissionItem

__all__ = [
    "PLAN_POSITION_STD_M",
    "PLAN_VELOCITY_STD_M_S",
    "HorizonPlanRun",
    "PlanInputError",
    "PlanRun",
    "StaticComparison",
    "constraint_options",
    "crowded_slots",
    "estimate_states",
    "formation_plan",
    "horizon_formation_plan",
    "mirror_ambiguous_ids",
    "mirror_ambiguous_targets",
    "mission_items",
    "objective_options",
    "plan_command_run",
    "plan_scenario",
    "plan_scenario_horizon",
    "scenario_estimates",
    "solve",
    "solve_horizon",
    "static_comparison",
    "write_mission_files",
]


class PlanInputError(ValueError):
    """What `mission-planner plan` cannot plan or write: one line per problem, naming the file
    and the key or the option."""


def crowded_slots(plan: FormationPlan, min_separation_m: float) -> str | None:
    """What to say of a static plan's slots closer than :data:`~mission_planner.formation.CROWDED_M`
    that no ``min_separation`` keeps apart (None: nothing)."""
    if plan.paths is not None or min_separation_m >= CROWDED_M:
        return None
    pairs = crowded_pairs(np.array([[slot.east, slot.north] for slot in plan.slots]))
    if not pairs:
        return None
    named = ", ".join(
        f"{plan.slots[i].vessel} and {plan.slots[k].vessel} {gap:.1f} m apart"
        for i, k, gap in pairs
    )
    return (
        f"slots closer than {CROWDED_M:g} m: {named}: two boats on one point collide, and "
        "[planner] min_separation keeps them apart"
    )


def mirror_ambiguous_ids(plan: FormationPlan, result: FormationResult) -> list[str]:
    """The ids of the targets a static plan's slots leave mirror ambiguous
    (FormationResult.mirror_ambiguous)."""
    if plan.paths is not None or not result.mirror_ambiguous.any():
        return []
    return [
        bound.id
        for bound, ambiguous in zip(plan.targets, result.mirror_ambiguous, strict=True)
        if ambiguous
    ]


def mirror_ambiguous_targets(plan: FormationPlan, result: FormationResult) -> str | None:
    """What to say of the targets a static plan's slots leave mirror ambiguous (None: none)."""
    flagged = mirror_ambiguous_ids(plan, result)
    if not flagged:
        return None
    return (
        f"slots nearly on one line: a round of ranges hardly tells {', '.join(flagged)} from "
        "its mirror image across that line, and a filter may settle there (more vessels, or "
        "the global method with more starts, may find a formation without it)"
    )


def objective_options(planner: Planner) -> dict[str, Any]:
    """The keywords of F (criterion, full Gaussian term, modem range) from a [planner] table."""
    return {
        "criterion": planner.criterion,
        "full_gaussian": planner.full_gaussian,
        "max_range": planner.max_range,
    }


def constraint_options(planner: Planner) -> dict[str, Any]:
    """The constraint keywords (area, separation, distance from the targets) from a [planner]
    table."""
    return {
        "area": planner.area,
        "min_separation": planner.min_separation,
        "max_distance": planner.max_distance,
    }


def solve(
    planner: Planner,
    noise: NoiseModel,
    vessels: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    method: Method | None = None,
) -> FormationResult:
    """The formation for ``targets`` (m, 2) at ``depth_m`` with the vessels now at ``vessels``."""
    return optimize_formation(
        vessels,
        targets,
        depth_m,
        noise,
        method=method or planner.method,
        weights=weights,
        starts=planner.starts,
        hops=planner.hops,
        seed=planner.seed,
        mu=planner.mu,
        **objective_options(planner),
        **constraint_options(planner),
    )


def estimate_states(
    estimates: list[TargetEstimate], now: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(states (m, 4), covariances (m, 4, 4), ages (m,)) of ``estimates`` for the horizon planner.

    State [east, north, ve, vn] (no velocity: 0 m/s); covariance blockdiag(position,
    velocity) as a TargetEstimate carries them (no velocity covariance: the broad prior of
    DEFAULT_VELOCITY_STD per axis); age ``now`` minus the estimate's time, at least 0 s.
    """
    # The horizon planner's modules are imported by its functions here: a static plan starts
    # without them.
    from mission_planner.formation.horizon import DEFAULT_VELOCITY_STD

    m = len(estimates)
    states = np.array([[e.east, e.north, e.ve or 0.0, e.vn or 0.0] for e in estimates])
    covariance = np.zeros((m, 4, 4))
    for j, estimate in enumerate(estimates):
        covariance[j, :2, :2] = estimate.covariance
        if estimate.velocity_covariance is None:
            covariance[j, 2:, 2:] = DEFAULT_VELOCITY_STD**2 * np.eye(2)
        else:
            covariance[j, 2:, 2:] = estimate.velocity_covariance
    ages = np.array([max(now - e.time, 0.0) for e in estimates])
    return states, covariance, ages


def solve_horizon(
    planner: Planner,
    noise: NoiseModel,
    vessels: np.ndarray,
    estimates: list[TargetEstimate],
    now: float,
    *,
    max_speed: np.ndarray,
    max_turn_rate: np.ndarray | None = None,
    heading_deg: np.ndarray | None = None,
    process_noise: float,
    ping_interval_s: float,
    weights: np.ndarray | None = None,
    previous: FormationPlan | None = None,
    vessel_ids: list[str] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> HorizonResult:
    """Each vessel's path over ``planner.horizon`` from ``vessels`` (n, 2) at ``now``, for the
    targets as ``estimates`` say they move (the tracker's motion model, ``process_noise`` q in
    m^2/s^3; one range per vessel and target every ``ping_interval_s``), within what a boat can
    follow: :func:`~mission_planner.formation.paths.followable_limits` of each vessel's top speed
    ``max_speed`` (n,) m/s and turn rate ``max_turn_rate`` (n,) deg/s (None: not known).

    With ``previous`` (a horizon FormationPlan of the same ``vessel_ids``, in order) the solve
    starts from its paths moved on by its age (a warm start), else cold (docs/math.md, "The
    horizon solver"). ``should_stop`` as :func:`~mission_planner.formation.optimize_horizon`'s.
    """
    from mission_planner.formation import followable_limits, optimize_horizon

    horizon = planner.horizon
    speed, turn_rate = followable_limits(max_speed, max_turn_rate, horizon.step_s)
    states, covariance, ages = estimate_states(estimates, now)
    initial = None
    if (
        previous is not None
        and previous.paths is not None
        and [path.vessel for path in previous.paths] == vessel_ids
    ):
        initial = _moved_on(previous, now, horizon.steps, horizon.step_s)
    return optimize_horizon(
        vessels,
        states,
        covariance,
        np.array([e.depth for e in estimates]),
        noise,
        max_speed=speed,
        max_turn_rate=turn_rate,
        heading_deg=heading_deg,
        horizon_s=horizon.horizon_s,
        step_s=horizon.step_s,
        process_noise=process_noise,
        estimate_age_s=ages,
        ranges_per_step=horizon.step_s / ping_interval_s,
        weights=weights,
        area=planner.area,
        min_separation=planner.min_separation,
        initial_paths=initial,
        seed=planner.seed,
        should_stop=should_stop,
        **objective_options(planner),
    )


def _moved_on(previous: FormationPlan, now: float, steps: int, step_s: float) -> np.ndarray:
    """``previous``'s paths at steps 1..K of a plan made at ``now``, (n, K, 2)."""
    from mission_planner.formation import shift_paths

    assert previous.paths is not None
    times = np.array([point.t for point in previous.paths[0].points])
    paths = np.array([[[p.east, p.north] for p in path.points] for path in previous.paths])
    at = now - previous.time + step_s * np.arange(1, steps + 1)
    return np.swapaxes(shift_paths(paths, times, at), 0, 1)


def horizon_formation_plan(
    result: HorizonResult,
    *,
    datum: Datum,
    vessel_ids: list[str],
    target_ids: list[str],
    depth_m: np.ndarray,
    plan_id: str,
    time: float,
    reason: str = "",
) -> FormationPlan:
    """The protocol message of a horizon plan: each vessel's path (``t`` s after ``time``, ENU and
    WGS84), its slot where the path ends (travel: the path's length), and each target where it is
    predicted at the end with its PCRLB RMSE there (metres)."""
    lat, lon = enu2geodetic(result.paths[..., 0], result.paths[..., 1], datum)
    paths = [
        VesselPath(
            vessel=vessel_id,
            points=[
                PathPoint(t=float(t), east=float(e), north=float(n), lat=float(a), lon=float(o))
                for t, (e, n), a, o in zip(
                    result.times_s, result.paths[i], lat[i], lon[i], strict=True
                )
            ],
        )
        for i, vessel_id in enumerate(vessel_ids)
    ]
    length = np.linalg.norm(np.diff(result.paths, axis=1), axis=-1).sum(axis=1)
    slots = [
        SlotAssignment(
            vessel=path.vessel,
            east=path.points[-1].east,
            north=path.points[-1].north,
            lat=path.points[-1].lat,
            lon=path.points[-1].lon,
            travel=float(travel),
        )
        for path, travel in zip(paths, length, strict=True)
    ]
    ends = result.target_tracks[:, -1]
    bounds = [
        TargetBound(
            id=target_id,
            east=float(end[0]),
            north=float(end[1]),
            depth=float(depth),
            crlb_rmse=_finite_or_none(bound),
        )
        for target_id, end, depth, bound in zip(
            target_ids, ends, depth_m, result.pcrlb_rmse[:, -1], strict=True
        )
    ]
    return FormationPlan(
        plan_id=plan_id,
        time=time,
        objective=_finite_or_none(result.objective),
        objective_before=_finite_or_none(result.start_objective),
        method="horizon",
        criterion=result.criterion,
        reason=reason,
        mode="horizon",
        slots=slots,
        targets=bounds,
        paths=paths,
    )


def plan_scenario(scenario: Scenario, *, method: Method | None = None) -> FormationResult:
    """The formation for the scenario's targets, the vessels at their start positions."""
    return solve(
        scenario.planner,
        scenario.noise.model(),
        np.array([[v.east, v.north] for v in scenario.vessels]),
        np.array([[t.east, t.north] for t in scenario.targets]),
        np.array([t.depth for t in scenario.targets]),
        weights=np.array([t.weight for t in scenario.targets]),
        method=method,
    )


PLAN_POSITION_STD_M = 2.0
"""How uncertain (1 sigma per axis, m) ``plan`` takes a scenario's targets to be known now."""
PLAN_VELOCITY_STD_M_S = 0.5
"""How uncertain (1 sigma per axis, m/s) ``plan`` takes the targets' velocities to be known."""


def _initial_velocity(target: Any) -> tuple[float, float]:
    """A scenario target's velocity at t = 0: (ve, vn), or along its first waypoint leg."""
    if target.waypoints is None or target.speed is None:
        return float(target.ve), float(target.vn)
    start = np.array([target.east, target.north])
    for waypoint in target.waypoints:
        leg = np.asarray(waypoint, dtype=float) - start
        length = float(np.hypot(*leg))
        if length > 0.0:
            return tuple(float(v) for v in target.speed * leg / length)  # type: ignore[return-value]
    return 0.0, 0.0


def scenario_estimates(scenario: Scenario) -> list[TargetEstimate]:
    """The scenario's targets at t = 0 as a tracker's estimates: where they are, their velocity
    (ve, vn, or along their first waypoint leg), PLAN_POSITION_STD_M and PLAN_VELOCITY_STD_M_S
    uncertain per axis."""
    estimates = []
    for target in scenario.targets:
        ve, vn = _initial_velocity(target)
        estimates.append(
            TargetEstimate(
                target=target.id,
                time=0.0,
                east=target.east,
                north=target.north,
                depth=target.depth,
                covariance=((PLAN_POSITION_STD_M**2, 0.0), (0.0, PLAN_POSITION_STD_M**2)),
                ve=ve,
                vn=vn,
                velocity_covariance=(
                    (PLAN_VELOCITY_STD_M_S**2, 0.0),
                    (0.0, PLAN_VELOCITY_STD_M_S**2),
                ),
            )
        )
    return estimates


def plan_scenario_horizon(scenario: Scenario) -> HorizonResult:
    """Each vessel's path over the scenario's [planner.horizon] from its start, for its targets
    as :func:`scenario_estimates` gives them, tracked as its [ekf] and [sim] say (process noise,
    one range per vessel and target every ping interval)."""
    vessels = scenario.vessels
    return solve_horizon(
        scenario.planner,
        scenario.noise.model(),
        np.array([[v.east, v.north] for v in vessels]),
        scenario_estimates(scenario),
        0.0,
        max_speed=np.array([v.max_speed for v in vessels]),
        max_turn_rate=np.array([v.max_turn_rate for v in vessels]),
        heading_deg=np.array([v.heading for v in vessels]),
        process_noise=scenario.ekf.process_noise,
        ping_interval_s=scenario.sim.ping_interval,
        weights=np.array([t.weight for t in scenario.targets]),
    )


@dataclass(frozen=True)
class StaticComparison:
    """Today's static policy over a horizon plan's time: ``slots`` (n, 2), the formation `plan`
    gives in static mode (None for one vessel, which has none and holds its place), driven to at
    top speed and held; ``paths`` (n, K + 1, 2) the vessels' positions at the plan's times;
    ``pcrlb_rmse`` (m, K + 1) each target's PCRLB RMSE there, metres."""

    slots: np.ndarray | None
    paths: np.ndarray
    pcrlb_rmse: np.ndarray


def static_comparison(
    scenario: Scenario, result: HorizonResult, *, method: Method | None = None
) -> StaticComparison:
    """The PCRLB of the static policy for the targets and times of ``result`` (a plan of
    :func:`plan_scenario_horizon`): the same tracker, prior and ranges, the vessels on their way
    to the static formation and then holding it."""
    from mission_planner.formation import position_bounds

    vessels = scenario.vessels
    starts = np.array([[v.east, v.north] for v in vessels])
    slots = None if len(vessels) < 2 else plan_scenario(scenario, method=method).slots
    goal = starts if slots is None else slots
    speed = np.array([v.max_speed for v in vessels])
    distance = np.hypot(*(goal - starts).T)
    reached = np.minimum(
        1.0, speed[:, None] * result.times_s[None, :] / np.maximum(distance, 1e-9)[:, None]
    )
    paths = starts[:, None, :] + reached[..., None] * (goal - starts)[:, None, :]
    planner = scenario.planner
    _, covariance, _ = estimate_states(scenario_estimates(scenario), 0.0)
    bound = position_bounds(
        np.swapaxes(paths[:, 1:], 0, 1),
        np.swapaxes(result.target_tracks, 0, 1),
        np.array([t.depth for t in scenario.targets]),
        covariance,
        scenario.noise.model(),
        step_s=result.step_s,
        process_noise=scenario.ekf.process_noise,
        full_gaussian=planner.full_gaussian,
        max_range=planner.max_range,
        ranges_per_step=result.step_s / scenario.sim.ping_interval,
    )
    return StaticComparison(slots, paths, bound.rmse.T.copy())


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def formation_plan(
    result: FormationResult,
    *,
    datum: Datum,
    vessel_ids: list[str],
    target_ids: list[str],
    targets: np.ndarray,
    depth_m: np.ndarray,
    plan_id: str,
    time: float,
    reason: str = "",
) -> FormationPlan:
    """The protocol message for ``result``: slots with WGS84 positions, per-target CRLB."""
    lat, lon = enu2geodetic(result.slots[:, 0], result.slots[:, 1], datum)
    slots = [
        SlotAssignment(
            vessel=vessel_id,
            east=float(slot[0]),
            north=float(slot[1]),
            lat=float(la),
            lon=float(lo),
            travel=float(travel),
        )
        for vessel_id, slot, la, lo, travel in zip(
            vessel_ids, result.slots, lat, lon, result.travel, strict=True
        )
    ]
    bounds = [
        TargetBound(
            id=target_id,
            east=float(position[0]),
            north=float(position[1]),
            depth=float(depth),
            crlb_rmse=_finite_or_none(bound),
        )
        for target_id, position, depth, bound in zip(
            target_ids, targets, depth_m, result.crlb_rmse, strict=True
        )
    ]
    return FormationPlan(
        plan_id=plan_id,
        time=time,
        objective=_finite_or_none(result.objective),
        objective_before=_finite_or_none(result.start_objective),
        method=result.method,
        criterion=result.criterion,
        reason=reason,
        slots=slots,
        targets=bounds,
    )


def mission_items(
    plan: FormationPlan,
    vessel_id: str,
    *,
    acceptance_radius_m: float,
    loiter_radius_m: float,
) -> list[MissionItem]:
    """The mission of ``vessel_id`` in ``plan``: go to its slot and hold it, or, for a horizon
    plan, its path with each leg's speed (protocol.missions.path_mission)."""
    # pymavlink's dialect is imported here, not with the module: `plan` without mission files
    # starts some 20 ms sooner.
    from protocol.missions import path_mission, slot_mission

    if plan.paths is not None:
        points = next(path.points for path in plan.paths if path.vessel == vessel_id)
        return path_mission(
            [(point.lat, point.lon) for point in points[1:]],
            [
                float(np.hypot(b.east - a.east, b.north - a.north) / (b.t - a.t))
                for a, b in pairwise(points)
            ],
            acceptance_radius_m=acceptance_radius_m,
            loiter_radius_m=loiter_radius_m,
        )
    slot = next(slot for slot in plan.slots if slot.vessel == vessel_id)
    return slot_mission(
        slot.lat,
        slot.lon,
        acceptance_radius_m=acceptance_radius_m,
        loiter_radius_m=loiter_radius_m,
    )


def write_mission_files(
    plan: FormationPlan,
    *,
    homes: dict[str, tuple[float, float, float]],
    acceptance_radius_m: float,
    loiter_radius_m: float,
    qgc_dir: Path | None = None,
    wpl_dir: Path | None = None,
) -> list[Path]:
    """One mission per vessel (:func:`mission_items`): ``{vessel}.plan`` and/or
    ``{vessel}.waypoints``; ``homes`` maps each vessel to its (lat, lon, alt). Returns the paths."""
    if qgc_dir is None and wpl_dir is None:
        return []
    from protocol.missions import write_qgc_plan, write_wpl

    written = []
    for directory in (d for d in (qgc_dir, wpl_dir) if d is not None):
        directory.mkdir(parents=True, exist_ok=True)
    for slot in plan.slots:
        items = mission_items(
            plan,
            slot.vessel,
            acceptance_radius_m=acceptance_radius_m,
            loiter_radius_m=loiter_radius_m,
        )
        if qgc_dir is not None:
            path = qgc_dir / f"{slot.vessel}.plan"
            write_qgc_plan(path, items, home=homes[slot.vessel])
            written.append(path)
        if wpl_dir is not None:
            path = wpl_dir / f"{slot.vessel}.waypoints"
            write_wpl(path, items, home=homes[slot.vessel])
            written.append(path)
    return written


@dataclass(frozen=True)
class PlanRun:
    """What `mission-planner plan` made: the plan message, the engine's result, the vessels'
    start positions (ENU m, in the plan's order), the files written, and what to say of slots
    too close together (:func:`crowded_slots`) and of targets they leave mirror ambiguous
    (:func:`mirror_ambiguous_targets`)."""

    plan: FormationPlan
    result: FormationResult
    starts: np.ndarray
    written: tuple[Path, ...]
    crowded: str | None = None
    mirror: str | None = None

    def report(self) -> PlanReport:
        """The protocol message of `mission-planner plan --json`."""
        return PlanReport(
            **self.plan.model_dump(),
            elapsed_s=self.result.elapsed_s,
            success=self.result.success,
            max_violation=self.result.max_violation,
            message=self.result.message,
            mirror_ambiguous=mirror_ambiguous_ids(self.plan, self.result),
        )


def plan_command_run(
    scenario_arg: str | Path,
    *,
    method: Method | None = None,
    mode: PlanMode | None = None,
    qgc_dir: Path | None = None,
    wpl_dir: Path | None = None,
    plot: Path | None = None,
) -> PlanRun | HorizonPlanRun:
    """Load a scenario (a file or a built-in name), plan its formation (its paths, in horizon
    mode; ``mode`` in place of the scenario's), write the mission files and the plot asked for;
    PlanInputError for anything that stops it (the CLI's exit 2)."""
    try:
        scenario_path, scenario = load_named_scenario(scenario_arg)
    except ScenarioError as exc:
        raise PlanInputError(str(exc)) from None
    if mode is not None:
        planner = scenario.planner.model_copy(update={"mode": mode})
        scenario = scenario.model_copy(update={"planner": planner})
    for directory, option in ((qgc_dir, "--qgc-dir"), (wpl_dir, "--wpl-dir")):
        if directory is not None and directory.exists() and not directory.is_dir():
            raise PlanInputError(f"{option}: {directory} exists and is not a directory")
    if scenario.planner.mode == "horizon":
        return _horizon_run(
            scenario_path, scenario, method=method, qgc_dir=qgc_dir, wpl_dir=wpl_dir, plot=plot
        )
    try:
        result = plan_scenario(scenario, method=method)
    except FormationError as exc:
        raise PlanInputError(f"{scenario_path}: {exc}") from None
    if not np.isfinite(result.objective):
        raise PlanInputError(
            f"{scenario_path}: "
            + _unobserved(
                scenario,
                "no formation found that observes every target from two or more directions "
                "(F = -inf)",
            )
        )
    if result.method == "paper" and not result.success:  # F is finite here: the constraints
        kept = [
            key
            for key, given in (
                ("planner.area", scenario.planner.area is not None),
                ("planner.min_separation", scenario.planner.min_separation > 0.0),
            )
            if given
        ]
        raise PlanInputError(
            f"{scenario_path}: planner.method: the paper's method keeps to no {' or '.join(kept)}, "
            f"and its formation breaks them by {result.max_violation:.2f} m: plan with "
            'method = "global" (or --method global), which does'
        )
    if result.method == "global" and not result.success:
        raise PlanInputError(
            f"{scenario_path}: planner.min_separation: no formation found that keeps the vessels "
            f"{scenario.planner.min_separation:g} m apart "
            + (
                "inside planner.area"
                if scenario.planner.area is not None
                else f"within planner.max_distance ({scenario.planner.max_distance:g} m) of the "
                "targets"
            )
            + f" (the best misses by {result.max_violation:.2f} m)"
        )

    datum = scenario.datum.geo()
    targets = np.array([[t.east, t.north] for t in scenario.targets])
    depth = np.array([t.depth for t in scenario.targets])
    vessel_ids = [v.id for v in scenario.vessels]
    plan = formation_plan(
        result,
        datum=datum,
        vessel_ids=vessel_ids,
        target_ids=[t.id for t in scenario.targets],
        targets=targets,
        depth_m=depth,
        plan_id=uuid.uuid4().hex[:12],
        time=0.0,
        reason="mission-planner plan",
    )
    starts = np.array([[v.east, v.north] for v in scenario.vessels])
    written: list[Path] = []
    try:
        written += write_mission_files(
            plan,
            homes=_homes(scenario),
            acceptance_radius_m=scenario.planner.acceptance_radius,
            loiter_radius_m=scenario.planner.loiter_radius,
            qgc_dir=qgc_dir,
            wpl_dir=wpl_dir,
        )
        if plot is not None:
            from mission_planner.plots import plot_formation  # matplotlib: only when asked

            plot_formation(
                plot,
                starts=starts,
                slots=result.slots,
                targets=targets,
                depth_m=depth,
                noise=scenario.noise.model(),
                vessel_ids=vessel_ids,
                target_ids=[t.id for t in scenario.targets],
                objective=result.objective,
                method=result.method,
                area=None if scenario.planner.area is None else np.array(scenario.planner.area),
                full_gaussian=scenario.planner.full_gaussian,
                max_range=scenario.planner.max_range,
            )
            written.append(plot)
    except OSError as exc:
        raise PlanInputError(_cannot_write(exc, written)) from None
    return PlanRun(
        plan,
        result,
        starts,
        tuple(written),
        crowded_slots(plan, scenario.planner.min_separation),
        mirror_ambiguous_targets(plan, result),
    )


def _unobserved(scenario: Scenario, found: str) -> str:
    """``found`` (what no plan does) led by the key to look at: a modem range that leaves targets
    out, else where the vessels were kept (the area, or the distance from the targets)."""
    planner = scenario.planner
    if planner.max_range is not None:
        return f"planner.max_range: {found}"
    where = (
        "inside planner.area"
        if planner.area is not None
        else f"within planner.max_distance ({planner.max_distance:g} m) of the targets"
    )
    return f"planner: {found} {where}"


def _cannot_write(exc: OSError, written: list[Path]) -> str:
    """The error of an output file that could not be written, naming those written before it."""
    before = f"; written before it: {', '.join(map(str, written))}" if written else ""
    return f"cannot write output: {exc}{before}"


def _homes(scenario: Scenario) -> dict[str, tuple[float, float, float]]:
    """Each vessel's start as (lat, lon, alt): the home of its mission files."""
    starts = np.array([[v.east, v.north] for v in scenario.vessels])
    lat, lon = enu2geodetic(starts[:, 0], starts[:, 1], scenario.datum.geo())
    return {
        v.id: (float(la), float(lo), 0.0)
        for v, la, lo in zip(scenario.vessels, lat, lon, strict=True)
    }


@dataclass(frozen=True)
class HorizonPlanRun:
    """What `mission-planner plan` made in horizon mode: the plan message (with its paths), the
    engine's result, the static formation's PCRLB over the same horizon, the tracker it assumed
    (``ranges_per_step``, ``process_noise``) and the files written."""

    plan: FormationPlan
    result: HorizonResult
    static: StaticComparison
    ranges_per_step: float
    process_noise: float
    written: tuple[Path, ...]


def _horizon_run(
    scenario_path: Path,
    scenario: Scenario,
    *,
    method: Method | None,
    qgc_dir: Path | None,
    wpl_dir: Path | None,
    plot: Path | None,
) -> HorizonPlanRun:
    """`plan` in horizon mode (``method`` chooses the static formation's method)."""
    vessel_ids = [v.id for v in scenario.vessels]
    target_ids = [t.id for t in scenario.targets]
    try:
        result = plan_scenario_horizon(scenario)
        static = static_comparison(scenario, result, method=method)
    except FormationError as exc:
        raise PlanInputError(f"{scenario_path}: {exc}") from None
    if not np.isfinite(result.objective):
        raise PlanInputError(
            f"{scenario_path}: "
            + _unobserved(scenario, "no paths found that observe every target (Phi = -inf)")
        )
    plan = horizon_formation_plan(
        result,
        datum=scenario.datum.geo(),
        vessel_ids=vessel_ids,
        target_ids=target_ids,
        depth_m=np.array([t.depth for t in scenario.targets]),
        plan_id=uuid.uuid4().hex[:12],
        time=0.0,
        reason="mission-planner plan",
    )
    written: list[Path] = []
    try:
        written += write_mission_files(
            plan,
            homes=_homes(scenario),
            acceptance_radius_m=scenario.planner.acceptance_radius,
            loiter_radius_m=scenario.planner.loiter_radius,
            qgc_dir=qgc_dir,
            wpl_dir=wpl_dir,
        )
        if plot is not None:
            from mission_planner.plots import plot_horizon  # matplotlib: only when asked

            plot_horizon(
                plot,
                times_s=result.times_s,
                paths=result.paths,
                target_tracks=result.target_tracks,
                pcrlb_rmse=result.pcrlb_rmse,
                static_paths=static.paths,
                static_rmse=static.pcrlb_rmse,
                vessel_ids=vessel_ids,
                target_ids=target_ids,
                title=f"Horizon plan: {result.times_s[-1]:.0f} s, Phi = {result.objective:.2f}",
                static_label="static formation" if static.slots is not None else "held in place",
                area=None if scenario.planner.area is None else np.array(scenario.planner.area),
            )
            written.append(plot)
    except OSError as exc:
        raise PlanInputError(_cannot_write(exc, written)) from None
    return HorizonPlanRun(
        plan,
        result,
        static,
        scenario.planner.horizon.step_s / scenario.sim.ping_interval,
        scenario.ekf.process_noise,
        tuple(written),
    )
