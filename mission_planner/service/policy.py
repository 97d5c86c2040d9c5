"""When to replan, and where to re-place a drifting fleet, as pure functions of what the daemon knows.

The operator's requests are the daemon's to answer; :func:`decide` replans when there is no plan
yet and every configured target has an estimate and enough vessels are online; when the set of online vessels differs from the plan's
(a vessel dropped out or came back); and on drift.

Drift is what re-placing the fleet now would gain (:func:`measure_drift`): F of the local optimum
reached from the plan's slots minus F of the slots, both for the targets where they will be when
re-placed vessels would arrive (moving targets, with ``predict_arrival``). The rule: replan when
that gain exceeds, by more than ``replan_threshold``, the smallest gain measured against the same
plan since it was made (its floor), and not within ``min_interval_s`` of the last drift replan.
The floor is the hysteresis, and it re-arms with every plan: a new plan starts a new floor, so a
drift that keeps growing (targets that keep moving) triggers again as soon as it has grown by the
threshold since the newest plan, however large it was before; estimate noise, which moves the
gain by far less than the threshold around its floor, never does. A drift replan re-places the
fleet with a local solve from the plan's slots carried along with the targets (:func:`re_place`),
which is what the drift measure promised, keeps the formation the last global plan chose (no
swing to an equivalent optimum elsewhere, no new shape unless it gains more than the threshold)
and takes milliseconds. From slots that observe a target no more (it left the modem range of all
but one of them: F is -inf there, and flat, so no local solve finds it again) the drift is
infinite and the drift replan a new plan (:func:`global_plan`).

Every plan for moving targets is made for where they will be half a ``min_interval_s`` after the
fleet is on station: the formation then lags as much before its next re-placement as it led after
this one, instead of lagging a whole interval. The fleet is on station when the last of the
vessels that reach their slots within a ``min_interval_s`` of the first is (:func:`arrival_time`);
a vessel that would take longer is re-placed on its way, and the vessels already with the targets
are not sent ahead of them to wait for it.

References
----------
docs/math.md, "Static plans for moving targets"; README, "When it replans".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from mission_planner.formation import FormationResult, NoiseModel, evaluate, optimize_formation
from mission_planner.plan import constraint_options, objective_options, solve
from protocol.messages import FormationPlan, TargetEstimate
from protocol.scenario import Planner, Policy

__all__ = [
    "Decision",
    "Drift",
    "PolicyState",
    "arrival_time",
    "decide",
    "global_plan",
    "measure_drift",
    "plan_drift",
    "planned_targets",
    "predict_positions",
    "re_place",
    "replan",
    "targets_move",
]


def predict_positions(estimates: list[TargetEstimate], at_time: float) -> np.ndarray:
    """Each target's position (m, 2) at ``at_time`` under constant velocity (none: static)."""
    positions = np.array([[e.east, e.north] for e in estimates], dtype=float)
    velocity = np.array([[e.ve or 0.0, e.vn or 0.0] for e in estimates], dtype=float)
    lead = np.array([max(at_time - e.time, 0.0) for e in estimates])
    return positions + velocity * lead[:, None]


def arrival_time(
    now: float,
    vessels: np.ndarray,
    slots: np.ndarray,
    max_speed_m_s: np.ndarray,
    interval_s: float,
) -> float:
    """When the fleet is on station, the time moving targets are predicted to (same time base;
    docs/math.md, "Static plans for moving targets").

    Each vessel arrives straight-line at its top speed; the fleet is on station when the last of
    the vessels that arrive within ``interval_s`` (the drift replans' ``min_interval_s``) of the
    first is. A vessel that would arrive later has its slot re-placed, carried along with the
    targets, before it gets there: its arrival is not when this formation is used.
    """
    travel = np.linalg.norm(np.asarray(slots) - np.asarray(vessels), axis=1)
    arrivals = travel / np.asarray(max_speed_m_s)
    if arrivals.size == 0:
        return now
    return now + float(np.max(arrivals[arrivals <= np.min(arrivals) + interval_s]))


def targets_move(estimates: list[TargetEstimate]) -> bool:
    """True if any estimate has a velocity."""
    return any((e.ve or 0.0) or (e.vn or 0.0) for e in estimates)


def _local_optimum(
    slots: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    planner: Planner,
    weights: np.ndarray | None,
    planned_targets: np.ndarray | None = None,
    reshape_threshold: float = 0.0,
) -> FormationResult:
    """Two local solves (one start each, no hops): from ``slots`` moved as the targets moved on
    average since ``planned_targets`` (F is translation invariant: targets that moved together
    leave the moved formation optimal, however far), and from ``slots`` as they are. The first
    is the plan's formation carried along; the second, a new shape, is taken only if it gains
    more than ``reshape_threshold`` over it, and leaves no target mirror ambiguous that the
    first does not. A solve from lagging slots can fall into another basin, which sends one
    vessel across the formation for a few hundredths of a nat while F sags until it is there
    (1.8 nats for 50 s, seen with AUVs at 1 m/s)."""

    def from_(start: np.ndarray) -> FormationResult:
        return optimize_formation(
            start,
            targets,
            depth_m,
            noise,
            weights=weights,
            starts=1,
            hops=0,
            **objective_options(planner),
            **constraint_options(planner),
        )

    here = from_(slots)
    if planned_targets is None:
        return here
    moved = from_(slots + np.mean(targets - planned_targets, axis=0))
    # a new shape that leaves a target mirror ambiguous gains nothing (formation.ambiguity)
    lined_up = bool(here.mirror_ambiguous.any()) and not moved.mirror_ambiguous.any()
    reshaped = not moved.success or (
        here.objective > moved.objective + reshape_threshold and not lined_up
    )
    better = here if reshaped else moved
    return replace(better, travel=np.linalg.norm(better.slots - slots, axis=1))


@dataclass(frozen=True)
class Drift:
    """What re-placing the fleet now would gain.

    ``time`` is when the gain is measured (when re-placed vessels would arrive; the estimates'
    time base), ``present`` F of the plan's slots and ``adjusted`` F of the local optimum from
    them, both for the targets predicted to ``time``; ``gain`` = adjusted - present (nats; +inf
    when the present slots observe a target no more).
    """

    time: float
    present: float
    adjusted: float

    @property
    def gain(self) -> float:
        if not math.isfinite(self.present):
            return math.inf
        return self.adjusted - self.present


def measure_drift(
    slots: np.ndarray,
    vessels: np.ndarray,
    max_speed_m_s: np.ndarray,
    estimates: list[TargetEstimate],
    now: float,
    depth_m: np.ndarray,
    noise: NoiseModel,
    planner: Planner,
    *,
    interval_s: float,
    weights: np.ndarray | None = None,
    predict_arrival: bool = True,
    planned_targets: np.ndarray | None = None,
    reshape_threshold: float = 0.0,
) -> Drift:
    """The drift of the plan's ``slots`` (m, 2) for the latest ``estimates`` at ``now``.

    ``vessels`` are the vessels' present positions (m, 2), row for row with ``slots``;
    ``planned_targets`` where the plan expected the targets (m, 2). For moving targets (with
    ``predict_arrival``) the local optimum for the targets now says where the fleet would go and,
    at ``max_speed_m_s``, when it would be on station (:func:`arrival_time`, with the drift
    replans' ``interval_s``); the drift is measured for the targets at that time. The local
    solves are a lower bound on the newly optimal F, cheap enough to run on every new estimate;
    a new shape counts only if it gains more than ``reshape_threshold`` over the plan's formation
    carried along (as in :func:`re_place`).
    """
    at = now
    if predict_arrival and targets_move(estimates):
        towards = _local_optimum(
            slots,
            predict_positions(estimates, now),
            depth_m,
            noise,
            planner,
            weights,
            planned_targets,
            reshape_threshold,
        )
        at = arrival_time(now, vessels, towards.slots, max_speed_m_s, interval_s)
    targets = predict_positions(estimates, at)
    present = evaluate(
        slots, targets, depth_m, noise, weights=weights, **objective_options(planner)
    )
    adjusted = _local_optimum(
        slots, targets, depth_m, noise, planner, weights, planned_targets, reshape_threshold
    )
    return Drift(at, float(present), float(adjusted.objective))


def re_place(
    slots: np.ndarray,
    vessels: np.ndarray,
    max_speed_m_s: np.ndarray,
    estimates: list[TargetEstimate],
    now: float,
    depth_m: np.ndarray,
    noise: NoiseModel,
    planner: Planner,
    *,
    interval_s: float,
    weights: np.ndarray | None = None,
    predict_arrival: bool = True,
    planned_targets: np.ndarray | None = None,
    lead_s: float = 0.0,
    reshape_threshold: float = 0.0,
) -> tuple[FormationResult, np.ndarray]:
    """The drift replan: the local optimum from the plan's ``slots`` (see :func:`measure_drift`)
    for the targets where they will be ``lead_s`` after the vessels (at ``vessels``) are on
    station there (:func:`arrival_time`), and those target positions.

    Slot i stays vessel i's; the result's ``travel`` and ``start_objective`` are from the vessels'
    present positions.
    """
    targets = predict_positions(estimates, now)
    local = (depth_m, noise, planner, weights, planned_targets, reshape_threshold)
    result = _local_optimum(slots, targets, *local)
    if predict_arrival and targets_move(estimates):
        arrival = arrival_time(now, vessels, result.slots, max_speed_m_s, interval_s)
        targets = predict_positions(estimates, arrival + lead_s)
        result = _local_optimum(slots, targets, *local)
    start = evaluate(
        vessels, targets, depth_m, noise, weights=weights, **objective_options(planner)
    )
    travel = np.linalg.norm(result.slots - vessels, axis=1)
    return replace(result, travel=travel, start_objective=float(start)), targets


def global_plan(
    planner: Planner,
    noise: NoiseModel,
    vessels: np.ndarray,
    max_speed_m_s: np.ndarray,
    estimates: list[TargetEstimate],
    now: float,
    depth_m: np.ndarray,
    *,
    interval_s: float,
    weights: np.ndarray | None = None,
    predict_arrival: bool = True,
    lead_s: float = 0.0,
) -> tuple[FormationResult, np.ndarray]:
    """A new plan (the ``planner``'s method, not a local re-placement) for the vessels at
    ``vessels``, and the target positions it is for: where the targets will be ``lead_s`` after
    the vessels are on station (:func:`arrival_time`, with the drift replans' ``interval_s``;
    moving targets, with ``predict_arrival``), else where they are now."""
    targets = predict_positions(estimates, now)
    result = solve(planner, noise, vessels, targets, depth_m, weights=weights)
    if predict_arrival and targets_move(estimates):
        arrival = arrival_time(now, vessels, result.slots, max_speed_m_s, interval_s)
        targets = predict_positions(estimates, arrival + lead_s)
        result = solve(planner, noise, vessels, targets, depth_m, weights=weights)
    return result, targets


def planned_targets(plan: FormationPlan, target_ids: Sequence[str]) -> np.ndarray | None:
    """Where ``plan`` expected each of ``target_ids`` (m, 2), or None if it did not say."""
    planned = {target.id: (target.east, target.north) for target in plan.targets}
    if any(target not in planned for target in target_ids):
        return None
    return np.array([planned[target] for target in target_ids])


def plan_drift(
    plan: FormationPlan,
    positions: Mapping[str, tuple[float, float]],
    max_speed_m_s: Mapping[str, float],
    estimates: list[TargetEstimate],
    now: float,
    noise: NoiseModel,
    planner: Planner,
    *,
    interval_s: float,
    weights: np.ndarray | None = None,
    predict_arrival: bool = True,
    reshape_threshold: float = 0.0,
) -> float | None:
    """The drift gain (:func:`measure_drift`) of ``plan``'s slots of the vessels at ``positions``
    (ENU m, by vessel id; the plan's other vessels left out), for ``estimates`` at ``now``; None
    when fewer than two of its vessels are there or no finite optimum was found."""
    planned = [s for s in plan.slots if s.vessel in positions]
    if len(planned) < 2:
        return None
    drift = measure_drift(
        np.array([[s.east, s.north] for s in planned]),
        np.array([positions[s.vessel] for s in planned], dtype=float),
        np.array([max_speed_m_s[s.vessel] for s in planned]),
        estimates,
        now,
        np.array([e.depth for e in estimates]),
        noise,
        planner,
        interval_s=interval_s,
        weights=weights,
        predict_arrival=predict_arrival,
        planned_targets=planned_targets(plan, [e.target for e in estimates]),
        reshape_threshold=reshape_threshold,
    )
    if not np.isfinite(drift.present):  # the slots observe a target no more: replan
        return math.inf
    return drift.gain if np.isfinite(drift.adjusted) else None


def replan(
    from_plan: FormationPlan | None,
    positions: Mapping[str, tuple[float, float]],
    max_speed_m_s: Mapping[str, float],
    estimates: list[TargetEstimate],
    now: float,
    noise: NoiseModel,
    planner: Planner,
    policy: Policy,
    *,
    weights: np.ndarray | None = None,
) -> tuple[FormationResult, np.ndarray]:
    """The plan for the vessels at ``positions`` (ENU m, by vessel id, in the plan's order) and the
    target positions it is for: ``from_plan``'s slots re-placed locally (a drift replan,
    :func:`re_place`), or with None a new plan (:func:`global_plan`); for moving targets where
    they will be half a ``policy.min_interval_s`` after the vessels are on station
    (:func:`arrival_time`).

    Raises FormationError when the planner cannot plan for these inputs.
    """
    vessel_ids = list(positions)
    vessels = np.array([positions[vessel_id] for vessel_id in vessel_ids], dtype=float)
    speeds = np.array([max_speed_m_s[vessel_id] for vessel_id in vessel_ids])
    depth = np.array([e.depth for e in estimates])
    lead = policy.min_interval_s / 2.0
    if from_plan is not None:
        slots = {slot.vessel: (slot.east, slot.north) for slot in from_plan.slots}
        result, targets = re_place(
            np.array([slots[vessel_id] for vessel_id in vessel_ids]),
            vessels,
            speeds,
            estimates,
            now,
            depth,
            noise,
            planner,
            interval_s=policy.min_interval_s,
            weights=weights,
            predict_arrival=policy.predict_arrival,
            planned_targets=planned_targets(from_plan, [e.target for e in estimates]),
            lead_s=lead,
            reshape_threshold=policy.replan_threshold,
        )
        if np.isfinite(result.objective):
            return result, targets
        # Beyond the modem range F is flat at -inf: from slots that lost a target, no local
        # re-placement finds it again, and a new plan is the drift replan.
    return global_plan(
        planner,
        noise,
        vessels,
        speeds,
        estimates,
        now,
        depth,
        interval_s=policy.min_interval_s,
        weights=weights,
        predict_arrival=policy.predict_arrival,
        lead_s=lead,
    )


@dataclass(frozen=True)
class PolicyState:
    """What the policy remembers: the plan its floor belongs to, the smallest drift gain measured
    against that plan (None: none yet), and when the last drift replan was."""

    plan_id: str | None = None
    floor: float | None = None
    last_drift_replan: float | None = None


@dataclass(frozen=True)
class Decision:
    """Whether to replan now, why, and the state to keep. ``drift``: the replan is for drift
    (a local re-placement), not a new global plan."""

    replan: bool
    reason: str
    state: PolicyState
    drift: bool = False


def decide(
    *,
    now: float,
    policy: Policy,
    state: PolicyState,
    missing_targets: list[str],
    online: list[str],
    planned: list[str] | None,
    gap: float | None,
    plan_id: str | None = None,
    configured: int | None = None,
    waited_s: float = float("inf"),
    unheard: Sequence[str] = (),
) -> Decision:
    """The replan decision (see the module docstring).

    Parameters
    ----------
    now : float
        The time of the latest estimate (the data's time base: sim time or UNIX time).
    missing_targets : list of str
        Configured targets without a usable estimate.
    online, planned : list of str
        The vessels online now, and those of the current plan (None: no plan yet).
    gap : float, optional
        The drift gain (:class:`Drift`) of the current plan for the latest estimates.
    plan_id : str, optional
        The current plan's id: a new one starts a new floor.
    configured, waited_s : int, float
        How many vessels the daemon commands, and how long it has been up (s): the first plan
        waits up to ``policy.first_plan_grace_s`` for all of them to come online.
    unheard : list of str
        The vessels not heard since the daemon started: within the same grace, a plan resumed
        from the plan log waits for its vessels among them (those are not lost yet). A vessel
        heard and then silent is lost at once, in the grace too.
    """
    if state.plan_id != plan_id:
        state = replace(state, plan_id=plan_id, floor=None)
    if missing_targets:
        return Decision(False, f"waiting for estimates of {', '.join(missing_targets)}", state)
    if len(online) < policy.min_online_vessels:
        return Decision(
            False,
            f"waiting for vessels: {len(online)} online, {policy.min_online_vessels} needed",
            state,
        )
    if planned is None:
        if (
            configured is not None
            and len(online) < configured
            and waited_s < policy.first_plan_grace_s
        ):
            return Decision(
                False, f"waiting for vessels: {len(online)} of {configured} online", state
            )
        return Decision(True, "first plan", state)
    lost = sorted(set(planned) - set(online))
    back = sorted(set(online) - set(planned))
    if lost and waited_s < policy.first_plan_grace_s and set(lost) <= set(unheard):
        return Decision(
            False, f"waiting for vessels: {len(online)} of {len(planned)} planned online", state
        )
    if lost or back:
        parts = [f"lost {', '.join(lost)}"] if lost else []
        parts += [f"back {', '.join(back)}"] if back else []
        return Decision(True, "fleet changed: " + "; ".join(parts), state)
    if gap is None:
        return Decision(False, "holding", state)
    if math.isfinite(gap):
        state = replace(state, floor=gap if state.floor is None else min(state.floor, gap))
    excess = gap - (state.floor if state.floor is not None else 0.0)
    if excess <= policy.replan_threshold:
        return Decision(False, "holding", state)
    # A last drift replan later than now was in the time base of a source that restarted since
    # (the simulator): else no drift replan until the new clock passed the old one.
    last = state.last_drift_replan
    since = None if last is None or last > now else now - last
    if since is not None and since < policy.min_interval_s:
        return Decision(
            False,
            f"drift {excess:.3f}, next replan in {policy.min_interval_s - since:.0f} s",
            state,
        )
    why = (
        f"F can gain {gap:.3f}, {excess:.3f} more than after the plan "
        f"(> {policy.replan_threshold:g})"
        if math.isfinite(gap)
        else "the plan's slots observe a target no more"
    )
    return Decision(True, f"drift: {why}", replace(state, last_drift_replan=now), drift=True)
