"""The replan policy as a table: noise, steady drift and a step, through the policy's own functions.

Each case runs the policy in a loop of its own, without a daemon: the targets move as the case
says, the estimates are the truth plus seeded noise, the vessels sit on their slots, and every
drift replan re-places them as the daemon would (service.policy.re_place).
"""

import functools

import numpy as np
import pytest
from scipy.optimize import brentq

from mission_planner.formation import NoiseModel, evaluate, optimize_formation
from mission_planner.service.config import Policy
from mission_planner.service.policy import (
    PolicyState,
    arrival_time,
    decide,
    global_plan,
    measure_drift,
    predict_positions,
    re_place,
    replan,
)
from protocol.messages import TargetEstimate
from protocol.scenario import Planner

NOISE = NoiseModel(sigma=0.1, eta=0.05, gamma=1.0)
PLANNER = Planner()
START = np.array([[-20.0, -20.0], [10.0, -15.0], [5.0, 25.0]])
DEPTH = np.full(3, 50.0)
SPEEDS = np.full(3, 2.5)
VESSELS = ["asv1", "asv2", "asv3"]
HEADING = np.array([0.8, 0.6])  # the direction of steady drift


@functools.cache
def optimal_slots():
    """The optimal formation for the targets at their start."""
    return optimize_formation(
        np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]]), START, DEPTH, NOISE, seed=0
    ).slots


def still_estimates(targets, *, depth_m):
    """Estimates at 100 s of targets (m, 2) holding still, 0.5 m std each way."""
    return [
        TargetEstimate(
            target=f"auv{j + 1}",
            time=100.0,
            east=float(east),
            north=float(north),
            depth=depth_m,
            covariance=((0.25, 0.0), (0.0, 0.25)),
        )
        for j, (east, north) in enumerate(targets)
    ]


def run(
    *,
    speed_m_s=0.0,
    step_at_s=None,
    step_m=(0.0, 0.0),
    position_std_m=0.5,
    velocity_std_m_s=0.02,
    duration_s,
    dt_s,
    min_interval_s=0.0,
    seed=0,
):
    """The times of the drift replans over ``duration_s``."""
    policy = Policy(replan_threshold=0.1, min_interval_s=min_interval_s)
    rng = np.random.default_rng(seed)
    velocity = speed_m_s * HEADING
    slots, planned = optimal_slots(), START
    state, plan, replans = PolicyState(), 0, []
    for t in np.arange(dt_s, duration_s + dt_s / 2, dt_s):
        truth = START + velocity * t
        if step_at_s is not None and t >= step_at_s:
            truth = truth + np.asarray(step_m)
        seen = truth + rng.normal(0.0, position_std_m, truth.shape)
        seen_velocity = velocity + rng.normal(0.0, velocity_std_m_s, truth.shape)
        estimates = [
            TargetEstimate(
                target=f"auv{j + 1}",
                time=float(t),
                east=float(e),
                north=float(n),
                depth=50.0,
                covariance=((position_std_m**2, 0.0), (0.0, position_std_m**2)),
                ve=float(ve),
                vn=float(vn),
            )
            for j, ((e, n), (ve, vn)) in enumerate(zip(seen, seen_velocity, strict=True))
        ]
        drift = measure_drift(
            slots,
            slots,
            SPEEDS,
            estimates,
            float(t),
            DEPTH,
            NOISE,
            PLANNER,
            interval_s=min_interval_s,
            planned_targets=planned,
        )
        decision = decide(
            now=float(t),
            policy=policy,
            state=state,
            missing_targets=[],
            online=VESSELS,
            planned=VESSELS,
            gap=drift.gain,
            plan_id=str(plan),
        )
        state = decision.state
        if decision.replan:
            assert decision.drift
            result, planned = re_place(
                slots,
                slots,
                SPEEDS,
                estimates,
                float(t),
                DEPTH,
                NOISE,
                PLANNER,
                interval_s=min_interval_s,
                planned_targets=planned,
                lead_s=min_interval_s / 2.0,  # as the daemon does
            )
            slots, plan = result.slots, plan + 1
            replans.append(float(t))
    return replans


def drift_distance_at_threshold(threshold=0.1):
    """How far the targets move along HEADING before the optimal formation loses ``threshold``."""
    slots = optimal_slots()
    best = evaluate(slots, START, DEPTH, NOISE)

    def loss(distance):
        return best - evaluate(slots, START + distance * HEADING, DEPTH, NOISE) - threshold

    return brentq(loss, 0.1, 30.0)


CASES = [
    # (id, options, check)
    ("noise only", {"duration_s": 900.0, "dt_s": 10.0, "position_std_m": 1.0}, "none"),
    ("steady 0.5 m/s", {"speed_m_s": 0.5, "duration_s": 200.0, "dt_s": 2.0}, "rate"),
    ("steady 1.5 m/s", {"speed_m_s": 1.5, "duration_s": 100.0, "dt_s": 1.0}, "rate"),
    (
        "steady 1.5 m/s, 20 s apart at least",
        {"speed_m_s": 1.5, "duration_s": 200.0, "dt_s": 4.0, "min_interval_s": 20.0},
        "interval",
    ),
    (
        "step of 60 m",
        {"step_at_s": 300.0, "step_m": (0.0, 60.0), "duration_s": 600.0, "dt_s": 10.0},
        "one",
    ),
]


@pytest.mark.parametrize(("options", "check"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_the_policy_replans_for_drift_and_never_for_noise(options, check):
    replans = run(**options)
    if check == "none":
        assert replans == []
    elif check == "one":
        assert len(replans) == 1
        assert options["step_at_s"] <= replans[0] <= options["step_at_s"] + options["dt_s"]
    elif check == "rate":
        # A replan each time the targets have moved the threshold's distance past the formation.
        expected_s = drift_distance_at_threshold() / options["speed_m_s"]
        intervals = np.diff(replans)
        assert len(replans) >= options["duration_s"] / expected_s * 0.6
        assert np.mean(intervals) == pytest.approx(expected_s, rel=0.3)
    else:
        assert np.diff(replans).min() >= options["min_interval_s"]
        assert len(replans) >= options["duration_s"] / options["min_interval_s"] - 2


def test_a_re_placement_carries_the_formation_along_unless_a_new_shape_gains_the_threshold():
    """A local optimum of the paper's targets (F 7.22; the global one is 7.37), the targets 30 m
    north of it (30 s of AUVs at 1 m/s): a solve from the lagging slots as they are falls into
    another basin (F +0.06, vessels 39-70 m off the carried formation); the formation carried
    along is kept unless the new shape gains more than the threshold."""
    local = optimize_formation(
        np.array([[-16.5, 61.8], [-59.6, 10.2], [-51.7, -48.9]]),
        START,
        DEPTH,
        NOISE,
        starts=1,
        hops=0,
    )
    moved_m = np.array([0.0, 30.0])
    estimates = still_estimates(START + moved_m, depth_m=50.0)

    def re_placed(reshape_threshold):
        result, _ = re_place(
            local.slots,
            local.slots,
            SPEEDS,
            estimates,
            100.0,
            DEPTH,
            NOISE,
            PLANNER,
            interval_s=Policy().min_interval_s,
            planned_targets=START,
            reshape_threshold=reshape_threshold,
        )
        off_m = np.linalg.norm(result.slots - (local.slots + moved_m), axis=1)
        return result.objective, off_m

    reshaped, off_m = re_placed(0.0)
    assert reshaped > local.objective + 0.03 and off_m.max() > 40.0
    carried, off_m = re_placed(0.1)
    assert carried == pytest.approx(local.objective, abs=1e-6) and off_m.max() < 1.0
    assert reshaped - carried < 0.1


def test_a_re_placement_takes_no_new_shape_that_lines_the_vessels_up():
    """Shallow targets (30 m, eta 0.02, gamma 1.5) 30 m south-west of the triangle planned for
    them: a solve from the lagging slots as they are ends with the vessels nearly on one line
    (F +0.04, every target mirror ambiguous); the triangle carried along is kept, even with no
    threshold."""
    shallow = NoiseModel(sigma=0.1, eta=0.02, gamma=1.5)
    depth = np.full(3, 30.0)
    triangle = optimize_formation(
        np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]]), START, depth, shallow
    )
    assert not triangle.mirror_ambiguous.any()
    moved_m = 30.0 * np.array([np.cos(np.radians(240.0)), np.sin(np.radians(240.0))])
    lined_up = optimize_formation(triangle.slots, START + moved_m, depth, shallow, starts=1, hops=0)
    assert lined_up.mirror_ambiguous.all()
    estimates = still_estimates(START + moved_m, depth_m=30.0)
    result, _ = re_place(
        triangle.slots,
        triangle.slots,
        SPEEDS,
        estimates,
        100.0,
        depth,
        shallow,
        PLANNER,
        interval_s=Policy().min_interval_s,
        planned_targets=START,
        reshape_threshold=0.0,
    )
    assert not result.mirror_ambiguous.any()
    assert result.objective == pytest.approx(lined_up.objective - 0.04, abs=0.01)
    np.testing.assert_allclose(result.slots, triangle.slots + moved_m, atol=1.0)


def test_a_resumed_plans_vessel_not_heard_yet_is_not_lost_within_the_grace():
    # A restarted daemon resumed its plan and heard two of its three vessels in its first
    # second: it replanned for two ("fleet changed: lost asv3"), then for three a second later.
    policy = Policy()

    def after(waited_s: float, unheard: list[str]):
        return decide(
            now=100.0,
            policy=policy,
            state=PolicyState(),
            missing_targets=[],
            online=["asv1", "asv2"],
            planned=VESSELS,
            gap=0.0,
            plan_id="resumed",
            configured=3,
            waited_s=waited_s,
            unheard=unheard,
        )

    early = after(1.0, ["asv3"])
    assert not early.replan
    assert early.reason == "waiting for vessels: 2 of 3 planned online"
    late = after(policy.first_plan_grace_s + 0.1, ["asv3"])
    assert late.replan and late.reason == "fleet changed: lost asv3"


def test_a_vessel_heard_and_then_silent_is_lost_within_the_grace_too():
    # A daemon slow to start planned with all three vessels in its fifth second, and one of
    # them went silent a second later: it waited out the grace ("2 of 3 planned online"), and
    # a link down for 4 s was never planned around.
    decision = decide(
        now=100.0,
        policy=Policy(),
        state=PolicyState(),
        missing_targets=[],
        online=["asv1", "asv2"],
        planned=VESSELS,
        gap=0.0,
        plan_id="first",
        configured=3,
        waited_s=1.0,
        unheard=[],
    )
    assert decision.replan and decision.reason == "fleet changed: lost asv3"


def test_a_restarted_clock_does_not_hold_back_drift_replans_until_it_passes_the_old_one():
    # The soak run's: the simulator restarted after 2800 s; the drift then grew to 6-12 nats and
    # "next replan in 1147 s" held the old formation for as long as the old run had lasted.
    policy = Policy(replan_threshold=0.1, min_interval_s=30.0)
    state = PolicyState(plan_id="restarted", floor=0.2, last_drift_replan=2800.0)

    def at(now_s: float):
        return decide(
            now=now_s,
            policy=policy,
            state=state,
            missing_targets=[],
            online=VESSELS,
            planned=VESSELS,
            gap=12.2,
            plan_id="restarted",
        )

    assert not at(2810.0).replan  # the same clock: within min_interval_s
    restarted = at(40.0)
    assert restarted.replan and restarted.drift
    assert restarted.state.last_drift_replan == 40.0  # the new clock's, from now on


# The field's survey (report-field, finding 2; plan 828851c7e0ca's inputs, rounded): two AUVs
# 50 m apart going north at 1.5-1.7 m/s on 600 m lanes, 50 m deep, estimates at 1205 s.
SURVEY_NOW_S = 1205.3


def survey_estimate(target, east, north, north_variance, ve, vn):
    """One AUV of the survey at SURVEY_NOW_S, 50 m deep (m, m^2, m/s)."""
    return TargetEstimate(
        target=target,
        time=SURVEY_NOW_S,
        east=east,
        north=north,
        depth=50.0,
        covariance=((0.25, 0.0), (0.0, north_variance)),
        ve=ve,
        vn=vn,
    )


SURVEY_ESTIMATES = [
    survey_estimate("auv1", 100.0, 208.4, 0.19, 0.13, 1.68),
    survey_estimate("auv2", 150.7, 208.2, 0.17, 0.24, 1.64),
]
SURVEY_PLANNER = Planner(method="global", max_range=1000.0, starts=8)
SURVEY_POLICY = Policy(replan_threshold=0.1, min_interval_s=30.0)
VESSEL_SPEED_M_S = 2.5


def survey_replan(positions):
    """A new plan (the daemon's replan) for the survey's vessels at ``positions`` (by id, m)."""
    return replan(
        None,
        positions,
        dict.fromkeys(positions, VESSEL_SPEED_M_S),
        SURVEY_ESTIMATES,
        SURVEY_NOW_S,
        NOISE,
        SURVEY_PLANNER,
        SURVEY_POLICY,
    )


def lead_at_arrival(vessels, result, targets):
    """For each vessel: how far (m, along the AUVs' track) the targets its plan is for are ahead
    of where the AUVs are when it reaches its slot straight-line at VESSEL_SPEED_M_S."""
    now = np.array([[e.east, e.north] for e in SURVEY_ESTIMATES])
    velocity = np.array([[e.ve, e.vn] for e in SURVEY_ESTIMATES])
    track = velocity.mean(axis=0) / np.linalg.norm(velocity.mean(axis=0))
    arrival_s = np.linalg.norm(result.slots - vessels, axis=1) / VESSEL_SPEED_M_S
    auvs = now.mean(axis=0) + velocity.mean(axis=0) * arrival_s[:, None]
    return (targets.mean(axis=0) - auvs) @ track


def test_a_vessel_back_from_far_away_does_not_send_the_vessels_with_the_auvs_ahead_of_them():
    """asv2 comes back from a link loss 430 m south of the AUVs, held on its old slot while the
    other three followed them. Predicted to asv2's arrival, the plan sent the three 92-133 m
    ahead of where the AUVs are when they get there (in the field, past the lane end: F 5.1 ->
    -1.3). Predicted to when the three are on station, they are sent 2-26 m ahead, within what
    the AUVs go in one re-placement interval (51 m); asv2 gets its slot in the formation, to be
    re-placed with it on its way."""
    positions = {
        "asv1": (129.4, 152.4),
        "asv2": (75.8, -220.1),
        "asv3": (196.0, 224.6),
        "asv4": (125.8, 258.7),
    }
    result, targets = survey_replan(positions)
    vessels = np.array(list(positions.values()))
    near = np.array([vessel != "asv2" for vessel in positions])
    auv_speed_m_s = max(np.hypot(e.ve, e.vn) for e in SURVEY_ESTIMATES)
    interval_m = auv_speed_m_s * SURVEY_POLICY.min_interval_s
    assert lead_at_arrival(vessels, result, targets)[near].max() < interval_m
    assert result.objective > 6.0


def test_a_fleet_far_from_the_auvs_is_planned_for_their_arrival_as_before():
    """All four vessels 1 km east of the AUVs: they arrive together (within 30 s of each other,
    400 s on), and the targets are predicted to the last one's arrival, as before."""
    positions = {f"asv{i + 1}": (1100.0, 150.0 + 50.0 * i) for i in range(4)}
    vessels = np.array(list(positions.values()))
    speeds = np.full(4, VESSEL_SPEED_M_S)
    depth = np.full(2, 50.0)
    now, _ = global_plan(
        SURVEY_PLANNER,
        NOISE,
        vessels,
        speeds,
        SURVEY_ESTIMATES,
        SURVEY_NOW_S,
        depth,
        interval_s=SURVEY_POLICY.min_interval_s,
        predict_arrival=False,
    )
    arrival_s = np.linalg.norm(now.slots - vessels, axis=1) / VESSEL_SPEED_M_S
    assert arrival_s.min() > 350.0 and np.ptp(arrival_s) < SURVEY_POLICY.min_interval_s
    _, targets = survey_replan(positions)
    lead_s = SURVEY_POLICY.min_interval_s / 2.0
    at_s = SURVEY_NOW_S + arrival_s.max() + lead_s
    np.testing.assert_allclose(targets, predict_positions(SURVEY_ESTIMATES, at_s))


def test_the_fleet_is_on_station_when_the_vessels_within_an_interval_of_the_first_are():
    # Arrivals 4, 10, 20 and 280 s: on station at 20 s; three arriving together 1.4 km off, at
    # the last of them.
    vessels = np.zeros((4, 2))
    slots = np.array([[10.0, 0.0], [25.0, 0.0], [50.0, 0.0], [700.0, 0.0]])  # at 2.5 m/s
    speeds = np.full(4, 2.5)
    assert arrival_time(100.0, vessels, slots, speeds, 30.0) == pytest.approx(120.0)
    assert arrival_time(100.0, vessels[:3], slots[:3] + 1000.0, speeds[:3], 30.0) == pytest.approx(
        100.0 + np.linalg.norm([1050.0, 1000.0]) / 2.5
    )
