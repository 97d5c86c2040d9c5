"""The solve service's answers (mission_planner.service.solve), in this process: a daemon step of
static mode through the policy's own functions, horizon plans, batches on worker processes."""

from __future__ import annotations

import numpy as np
import pytest

from mission_planner.service.policy import PolicyState, decide, plan_drift, replan
from mission_planner.service.solve import Solver, answer
from protocol.messages import (
    MAX_PAYLOAD_BYTES,
    MAX_SOLVE_PAYLOAD_BYTES,
    DecodeError,
    PolicyMemory,
    SolveCase,
    SolveRequest,
    SolveVessel,
    TargetEstimate,
    decode,
    encode,
)
from protocol.noise import NoiseModel
from protocol.scenario import DatumTable, Planner, Policy
from tests.support.paths import leg_speeds, turns_deg

DATUM = DatumTable(lat=47.0, lon=8.0)
POLICY = Policy(replan_threshold=0.1, min_interval_s=20.0)
START = [(-20.0, -70.0), (0.0, -80.0), (20.0, -70.0)]


def estimates(time_s: float, shift_m: float = 0.0, speed: float = 0.0) -> list[TargetEstimate]:
    moved = shift_m + speed * time_s
    return [
        TargetEstimate(
            target=target,
            time=time_s,
            east=east + moved,
            north=north,
            depth=50.0,
            covariance=((0.5, 0.0), (0.0, 0.5)),
            ve=speed,
            vn=0.0,
            velocity_covariance=((0.04, 0.0), (0.0, 0.04)),
        )
        for target, (east, north) in (("auv1", (-20.0, -20.0)), ("auv2", (25.0, 10.0)))
    ]


def vessels(positions=START) -> list[SolveVessel]:
    return [
        SolveVessel(id=f"asv{i + 1}", east=e, north=n, max_speed=2.5, max_turn_rate=30.0)
        for i, (e, n) in enumerate(positions)
    ]


def request(kind: str, cases: list[SolveCase], **fields) -> SolveRequest:
    planner = Planner(starts=4, max_range=1000.0)
    return SolveRequest(
        kind=kind, datum=DATUM, planner=planner, policy=POLICY, cases=cases, **fields
    )


def test_a_policy_step_is_the_daemons_rule_first_plan_then_hold_then_drift():
    first = answer(
        request("policy", [SolveCase(time=5.0, estimates=estimates(5.0), vessels=vessels())])
    )
    outcome = first.outcomes[0]
    assert outcome.replanned and outcome.reason == "first plan" and outcome.plan is not None
    plan = outcome.plan
    assert [slot.vessel for slot in plan.slots] == ["asv1", "asv2", "asv3"]
    # The same estimates a second later: drift measured against the new plan, the floor set.
    at_slots = vessels([(s.east, s.north) for s in plan.slots])
    again = SolveCase(
        time=6.0, estimates=estimates(6.0), vessels=at_slots, plan=plan, memory=outcome.memory
    )
    held = answer(request("policy", [again])).outcomes[0]
    assert not held.replanned and held.reason == "holding"
    assert held.memory.plan_id == plan.plan_id and held.memory.floor == pytest.approx(held.gap)
    assert held.gap is not None and held.gap < POLICY.replan_threshold
    # 60 m later: a drift replan, a local re-placement of the same vessels' slots.
    moved = SolveCase(
        time=30.0,
        estimates=estimates(30.0, shift_m=60.0),
        vessels=at_slots,
        plan=plan,
        memory=held.memory,
    )
    drifted = answer(request("policy", [moved])).outcomes[0]
    assert drifted.replanned and drifted.reason.startswith("drift:")
    assert drifted.memory.last_drift_replan == 30.0
    assert drifted.plan is not None and drifted.plan.plan_id != plan.plan_id
    shift = np.mean([s.east for s in drifted.plan.slots]) - np.mean([s.east for s in plan.slots])
    assert shift == pytest.approx(60.0, abs=5.0)


def test_the_policy_step_takes_the_daemons_own_functions():
    """The outcome is what decide, plan_drift and replan give for the same inputs: the service
    applies the one rule, it has none of its own."""
    first = answer(
        request("policy", [SolveCase(time=5.0, estimates=estimates(5.0), vessels=vessels())])
    )
    plan = first.outcomes[0].plan
    assert plan is not None
    later = estimates(40.0, shift_m=30.0)
    memory = PolicyMemory(plan_id=plan.plan_id, floor=0.0)  # a floor measured before
    case = SolveCase(time=40.0, estimates=later, vessels=vessels(), plan=plan, memory=memory)
    outcome = answer(request("policy", [case])).outcomes[0]
    positions = {v.id: (v.east, v.north) for v in vessels()}
    speeds = dict.fromkeys(positions, 2.5)
    noise = NoiseModel()
    planner = Planner(starts=4, max_range=1000.0)
    gap = plan_drift(
        plan,
        positions,
        speeds,
        later,
        40.0,
        noise,
        planner,
        interval_s=POLICY.min_interval_s,
        weights=None,
        predict_arrival=POLICY.predict_arrival,
        reshape_threshold=POLICY.replan_threshold,
    )
    decision = decide(
        now=40.0,
        policy=POLICY,
        state=PolicyState(memory.plan_id, memory.floor, memory.last_drift_replan),
        missing_targets=[],
        online=list(positions),
        planned=[s.vessel for s in plan.slots],
        gap=gap,
        plan_id=plan.plan_id,
        configured=3,
    )
    assert outcome.gap == pytest.approx(gap, rel=1e-12)
    assert (outcome.replanned, outcome.reason) == (decision.replan, decision.reason)
    assert decision.replan and decision.drift
    result, _ = replan(plan, positions, speeds, later, 40.0, noise, planner, POLICY)
    assert outcome.plan is not None
    np.testing.assert_allclose([[s.east, s.north] for s in outcome.plan.slots], result.slots)


def test_one_vessel_gets_no_static_plan_and_says_why():
    case = SolveCase(time=5.0, estimates=estimates(5.0), vessels=vessels(START[:1]))
    outcome = answer(request("policy", [case])).outcomes[0]
    assert not outcome.replanned and outcome.plan is None
    assert outcome.reason == "waiting for vessels: 1 online, 2 needed"


def test_horizon_cases_plan_paths_from_the_vessels_within_their_speed_then_warm():
    # Slow-turning boats, 5 deg/s: at most 50 degrees a 10 s step
    slow = [vessel.model_copy(update={"max_turn_rate": 5.0}) for vessel in vessels()]
    case = SolveCase(time=5.0, estimates=estimates(5.0, speed=1.5), vessels=slow)
    cold = answer(request("horizon", [case], process_noise=0.01)).outcomes[0]
    assert cold.replanned and cold.reason.startswith("horizon (cold start")
    plan = cold.plan
    assert plan is not None and plan.mode == "horizon" and plan.paths is not None
    points = np.array([[[p.east, p.north] for p in path.points] for path in plan.paths])
    times = np.array([p.t for p in plan.paths[0].points])
    assert points.shape == (3, 13, 2) and times[-1] == 120.0
    np.testing.assert_allclose(points[:, 0], START)
    # What a boat can follow, as the daemon plans it: 0.8 of the vessels' 2.5 m/s, and their
    # own turn rate, from their heading (north) on.
    assert leg_speeds(points, 10.0).max() <= 0.8 * 2.5 + 1e-6
    assert turns_deg(points, [0.0, 0.0, 0.0]).max() <= 50.0 + 1e-3
    assert [(s.east, s.north) for s in plan.slots] == [tuple(p[-1]) for p in points]
    # Ten seconds on, from where the vessels got to: warm from the plan moved on one step.
    there = vessels([tuple(p) for p in points[:, 1]])
    warm_case = SolveCase(time=15.0, estimates=estimates(15.0, speed=1.5), vessels=there, plan=plan)
    warm = answer(request("horizon", [warm_case], process_noise=0.01)).outcomes[0]
    assert warm.reason.startswith("horizon (warm start")


def test_one_vessel_gets_a_horizon_path_that_moves():
    case = SolveCase(time=0.0, estimates=estimates(0.0)[:1], vessels=vessels(START[:1]))
    outcome = answer(request("horizon", [case], process_noise=0.01)).outcomes[0]
    assert outcome.plan is not None and outcome.plan.paths is not None
    path = np.array([[p.east, p.north] for p in outcome.plan.paths[0].points])
    assert np.linalg.norm(np.diff(path, axis=0), axis=-1).sum() > 100.0  # it keeps moving
    bound = outcome.plan.targets[0].crlb_rmse
    assert bound is not None and bound < 5.0


@pytest.mark.io
def test_a_batch_on_worker_processes_is_answered_in_order_as_in_one_process():
    cases = [
        SolveCase(time=5.0, estimates=estimates(5.0, shift_m=shift, speed=1.0), vessels=vessels())
        for shift in (0.0, 40.0, 80.0)
    ]
    batch = request("horizon", cases, process_noise=0.01)
    alone = answer(batch)
    with Solver(workers=2) as solver:
        pooled = solver.answer(batch)
    for one, other in zip(alone.outcomes, pooled.outcomes, strict=True):
        assert one.plan is not None and other.plan is not None
        assert [s.east for s in one.plan.slots] == [s.east for s in other.plan.slots]


def test_a_batch_beyond_the_message_bound_decodes_only_with_the_solve_bound():
    cases = [SolveCase(time=5.0, estimates=estimates(5.0), vessels=vessels())] * 200
    payload = encode(request("policy", cases))
    assert MAX_PAYLOAD_BYTES < len(payload) < MAX_SOLVE_PAYLOAD_BYTES
    with pytest.raises(DecodeError) as raised:
        decode(SolveRequest, payload)
    assert raised.value.cause == "oversize"
    assert len(decode(SolveRequest, payload, max_bytes=MAX_SOLVE_PAYLOAD_BYTES).cases) == 200


def test_slots_that_lost_the_targets_out_of_modem_range_are_replaced_by_a_new_plan():
    # The AUVs part, 1.1 km north and south: beyond the 1000 m modem range of every slot, and
    # their mean has not moved. F is -inf there and flat, no local re-placement finds them again,
    # and the policy held the fleet for ever ("holding").
    fleet = vessels([*START, (0.0, -90.0)])
    first = answer(
        request("policy", [SolveCase(time=5.0, estimates=estimates(5.0), vessels=fleet)])
    )
    plan = first.outcomes[0].plan
    assert plan is not None
    apart = {"auv1": (-20.0, -1100.0), "auv2": (25.0, 1100.0)}
    away = [
        e.model_copy(update=dict(zip(("east", "north"), apart[e.target], strict=True)))
        for e in estimates(60.0)
    ]
    at_slots = vessels([(s.east, s.north) for s in plan.slots])
    case = SolveCase(
        time=60.0, estimates=away, vessels=at_slots, plan=plan, memory=first.outcomes[0].memory
    )
    outcome = answer(request("policy", [case])).outcomes[0]
    assert outcome.gap is None  # infinite, which JSON does not carry
    assert outcome.replanned, outcome.reason
    assert outcome.reason == "drift: the plan's slots observe a target no more"
    assert outcome.plan is not None and np.isfinite(outcome.plan.objective)
    slots = np.array([[s.east, s.north] for s in outcome.plan.slots])
    for target in apart.values():
        heard = np.hypot(np.linalg.norm(slots - target, axis=1), 50.0) <= 1000.0
        assert heard.sum() >= 2  # each AUV observed again
