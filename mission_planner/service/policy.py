"""When to replan, as pure functions of what the daemon knows.

Replan when the operator asks; when there is no plan yet and every configured target has an
estimate and enough vessels are online; when the set of online vessels differs from the plan's
(a vessel dropped out or came back); and on drift: when the newly optimal F exceeds the present
formation's F, both for the latest estimates, by more than a threshold, with hysteresis (after a
drift replan, drift must fall below ``threshold * rearm_fraction`` before it can trigger again)
and a minimum interval between drift replans.

Moving targets are planned for where they will be when the vessels arrive.

References
----------
MATH.md, "Going further than the paper" (moving targets: evaluate at the predicted position).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mission_planner.formation import NoiseModel, evaluate, optimize_formation
from mission_planner.plan import constraint_options, objective_options
from mission_planner.service.config import Policy
from protocol.messages import TargetEstimate
from protocol.scenario import Planner

__all__ = [
    "Decision",
    "PolicyState",
    "arrival_time",
    "decide",
    "drift",
    "predict_positions",
]


def predict_positions(estimates: list[TargetEstimate], at_time: float) -> np.ndarray:
    """Each target's position (m, 2) at ``at_time`` under constant velocity (none: static)."""
    positions = np.array([[e.east, e.north] for e in estimates], dtype=float)
    velocity = np.array([[e.ve or 0.0, e.vn or 0.0] for e in estimates], dtype=float)
    lead = np.array([max(at_time - e.time, 0.0) for e in estimates])
    return positions + velocity * lead[:, None]


def arrival_time(
    now: float, vessels: np.ndarray, slots: np.ndarray, max_speed_m_s: np.ndarray
) -> float:
    """When the last vessel reaches its slot, straight-line at its top speed (same time base)."""
    travel = np.linalg.norm(np.asarray(slots) - np.asarray(vessels), axis=1)
    return now + float(np.max(travel / np.asarray(max_speed_m_s), initial=0.0))


def drift(
    slots: np.ndarray,
    targets: np.ndarray,
    depth_m: np.ndarray,
    noise: NoiseModel,
    planner: Planner,
    *,
    weights: np.ndarray | None = None,
) -> tuple[float, float]:
    """(F of the present slots, F of the local optimum reached from them) for the targets.

    The local solve (one start, no hops) is a lower bound on the newly optimal F: cheap enough to
    run on every new estimate, and it is what the fleet would gain by adjusting.
    """
    present = evaluate(
        slots, targets, depth_m, noise, weights=weights, **objective_options(planner)
    )
    adjusted = optimize_formation(
        slots,
        targets,
        depth_m,
        noise,
        weights=weights,
        starts=1,
        hops=0,
        **objective_options(planner),
        **constraint_options(planner),
    )
    return present, adjusted.objective


@dataclass(frozen=True)
class PolicyState:
    """What the policy remembers: whether drift may trigger, and when the last drift replan was."""

    armed: bool = True
    last_drift_replan: float | None = None


@dataclass(frozen=True)
class Decision:
    """Whether to replan now, why, and the state to keep."""

    replan: bool
    reason: str
    state: PolicyState
    gap: float | None = None


def decide(
    *,
    now: float,
    policy: Policy,
    state: PolicyState,
    missing_targets: list[str],
    online: list[str],
    planned: list[str] | None,
    gap: float | None,
    operator: str | None = None,
    configured: int | None = None,
    waited_s: float = float("inf"),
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
        Newly optimal F minus the present formation's F, for the latest estimates.
    operator : str, optional
        The operator's reason, when the operator asked for a replan.
    configured, waited_s : int, float
        How many vessels the daemon commands, and how long it has been up (s): the first plan
        waits up to ``policy.first_plan_grace_s`` for all of them to come online.
    """
    if operator is not None:
        return Decision(True, f"operator: {operator}" if operator else "operator", state, gap)
    if missing_targets:
        return Decision(False, f"waiting for estimates of {', '.join(missing_targets)}", state, gap)
    if len(online) < policy.min_online_vessels:
        return Decision(
            False,
            f"waiting for vessels: {len(online)} online, {policy.min_online_vessels} needed",
            state,
            gap,
        )
    if planned is None:
        if (
            configured is not None
            and len(online) < configured
            and waited_s < policy.first_plan_grace_s
        ):
            return Decision(
                False, f"waiting for vessels: {len(online)} of {configured} online", state, gap
            )
        return Decision(True, "first plan", state, gap)
    lost = sorted(set(planned) - set(online))
    back = sorted(set(online) - set(planned))
    if lost or back:
        parts = [f"lost {', '.join(lost)}"] if lost else []
        parts += [f"back {', '.join(back)}"] if back else []
        return Decision(True, "fleet changed: " + "; ".join(parts), state, gap)
    if gap is None:
        return Decision(False, "holding", state, gap)
    if not state.armed and gap < policy.replan_threshold * policy.rearm_fraction:
        state = replace(state, armed=True)
    if state.armed and gap > policy.replan_threshold:
        since = None if state.last_drift_replan is None else now - state.last_drift_replan
        if since is not None and since < policy.min_interval_s:
            return Decision(
                False,
                f"drift {gap:.3f}, next replan in {policy.min_interval_s - since:.0f} s",
                state,
                gap,
            )
        return Decision(
            True,
            f"drift: F can gain {gap:.3f} > {policy.replan_threshold:g}",
            PolicyState(armed=False, last_drift_replan=now),
            gap,
        )
    return Decision(False, "holding", state, gap)
