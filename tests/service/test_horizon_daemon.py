"""The planner daemon in horizon mode against scripted vessels (no sockets): paths re-planned
every period, GUIDED execution and path missions, status, plan log, one vessel."""

import itertools
import threading
import time

import numpy as np
import pytest

from mission_planner.formation import SolveStoppedError
from mission_planner.plan import plan_scenario_horizon, scenario_estimates
from mission_planner.service import daemon as daemon_module
from mission_planner.service.config import ConfigError, parse_config
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.planlog import PlanLog
from mission_planner.service.solve import answer
from mission_planner.service.vessels import VesselError
from protocol import keys
from protocol.geo import geodetic2enu
from protocol.messages import (
    FormationPlan,
    ReplanRequest,
    SolveCase,
    SolveRequest,
    SolveVessel,
    encode,
)
from protocol.scenarios import load_named_scenario
from protocol.vocabulary import LinkState
from tests.support.net import wait_for
from tests.support.paths import leg_speeds

from .fakes import (
    DATUM,
    STARTS,
    TARGETS,
    FakeGuidedVessel,
    FakeVessel,
    clock_payload,
    config_data,
    during_the_solve,
    estimate_payload,
    fleet,
    guided_fleet,
    make_config,
)

VELOCITY = (1.0, 0.5)  # every target's, m/s
HORIZON = {"mode": "horizon", "horizon": {"horizon_s": 60.0, "step_s": 10.0, "period_s": 10.0}}


def horizon_config(execution="guided", **overrides):
    planner = {**HORIZON, "horizon": {**HORIZON["horizon"], "execution": execution}}
    return make_config(planner=planner, tracker={"process_noise": 0.01}, **overrides)


@pytest.fixture
def running(tmp_path):
    """A daemon in horizon mode; yields (daemon, vessels, log) and stops it."""
    started = []

    def launch(config=None, vessels=None):
        vessels = vessels if vessels is not None else guided_fleet()
        log = PlanLog(tmp_path / f"plans-{len(started)}.sqlite")
        daemon = PlannerDaemon(config or horizon_config(), vessels, log)
        daemon.start()
        started.append((daemon, log))
        return daemon, vessels, log

    yield launch
    for daemon, log in started:
        daemon.stop(5.0)
        log.close()


def at(daemon, time_s, targets=TARGETS):
    """The simulator's clock and every target's estimate at ``time_s`` (they move at VELOCITY)."""
    daemon.ingest_clock(clock_payload(time_s))
    for target, (east, north) in targets.items():
        daemon.ingest_estimate(
            *estimate_payload(
                target,
                east + VELOCITY[0] * time_s,
                north + VELOCITY[1] * time_s,
                time_s=time_s,
                ve=VELOCITY[0],
                vn=VELOCITY[1],
            )
        )


def plan_of(daemon):
    return daemon.status().plan


def mission_of(daemon, vessel_id):
    return {v.vessel: v.mission for v in daemon.status().vessels}[vessel_id]


def enu(lat, lon):
    east, north = geodetic2enu(lat, lon, DATUM)
    return float(east), float(north)


def test_the_first_plan_gives_every_vessel_a_path_and_drives_it_in_guided(running):
    daemon, vessels, log = running()
    starts = {vessel_id: enu(v.lat, v.lon) for vessel_id, v in vessels.items()}
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    plan = plan_of(daemon)
    assert plan.mode == "horizon" and plan.reason == "first plan"
    assert [path.vessel for path in plan.paths] == list(vessels)
    for path in plan.paths:
        assert [point.t for point in path.points] == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
        first = path.points[0]
        assert (first.east, first.north) == pytest.approx(starts[path.vessel], abs=1e-6)
        legs = np.hypot(*np.diff([[p.east, p.north] for p in path.points], axis=0).T)
        assert np.all(legs <= 2.0 * 10.0 + 1e-3)  # max_speed 2 m/s
    for vessel in vessels.values():
        assert vessel.engaged == 1 and vessel.mode == "GUIDED" and vessel.armed
        assert 0.2 <= vessel.speeds[0] <= 2.0
    # Streamed once a second of the simulator's clock, carried on at its pace between samples.
    assert wait_for(lambda: all(len(v.targets) >= 3 for v in vessels.values()), timeout_s=10.0)
    logged = log.plans()[-1]
    assert logged.plan_id == plan.plan_id and logged.paths == plan.paths
    assert {u.vessel for u in log.uploads(plan.plan_id) if u.result == "ok"} == set(vessels)


def test_a_vessel_that_refuses_the_speed_is_engaged_and_asked_again_with_the_next_targets(running):
    # Rover answers ACCEPTED wherever it can take a speed, even where it does not use it; a
    # refusal (FAILED) does not undo the engagement, and the speed goes again after each target
    daemon, vessels, log = running(vessels=guided_fleet(refuses_speed=True))
    at(daemon, 0.0)
    assert wait_for(lambda: all(len(v.refused) >= 2 for v in vessels.values()), timeout_s=10.0)
    plan = plan_of(daemon)
    assert wait_for(
        lambda: {u.vessel for u in log.uploads(plan.plan_id) if u.result == "ok"} == set(vessels),
        timeout_s=10.0,
    )
    assert all(u.result == "ok" for u in log.uploads(plan.plan_id))  # no attempt failed
    assert all(v.engaged == 1 and v.mode == "GUIDED" for v in vessels.values())
    assert all(vessel.mission == "following" for vessel in daemon.status().vessels)


def test_it_plans_again_every_period_from_where_the_vessels_are(running):
    daemon, vessels, log = running()
    # The simulator's clock at 10x: at 25x a solve of 0.16 s under load (6) made it 4 s late.
    for time_s in np.arange(0.0, 31.0, 1.0):
        at(daemon, float(time_s))
        wait_for(  # the plan of this period made before the clock moves on
            lambda t=time_s: plan_of(daemon) is not None and t - plan_of(daemon).time < 10.0,
            timeout_s=5.0,
        )
        time.sleep(0.1)
    plans = [plan for plan in log.plans() if plan.mode == "horizon"]
    assert [plan.reason for plan in plans] == ["first plan", "period", "period", "period"]
    # Each made for as much later as the last reached the vessels late (here: its solve, at 10x).
    assert [plan.time for plan in plans] == pytest.approx([0.0, 10.0, 20.0, 30.0], abs=3.0)
    assert all(later.time > plan.time + 9.0 for plan, later in itertools.pairwise(plans))
    for plan in plans[1:]:
        for path in plan.paths:
            track = np.array([enu(lat, lon) for lat, lon in vessels[path.vessel].track])
            start = np.array([path.points[0].east, path.points[0].north])
            # Where the vessel was, or was driving to (the fake jumps 10-25 m at a time).
            assert np.min(np.hypot(*(track - start).T)) < 15.0
            assert np.hypot(*(track[0] - start)) > 20.0  # not where it started
    assert all(vessel.engaged == 1 for vessel in vessels.values())  # once, then it follows


def test_a_restarted_simulator_is_planned_for_in_its_own_time_base(running):
    # The field report's run: 1000 s in, the simulator restarted at 0, and no period plan came
    # until its new clock passed the old plan's time (100 s of wall time at 10x).
    daemon, _, log = running()
    at(daemon, 1000.0)
    assert wait_for(lambda: plan_of(daemon) is not None, timeout_s=10.0)
    at(daemon, 1.0)  # the simulator restarted
    assert wait_for(lambda: plan_of(daemon).time < 100.0, timeout_s=10.0)
    plans = [plan for plan in log.plans() if plan.mode == "horizon"]
    assert [plan.reason for plan in plans][:2] == ["first plan", "period"]
    assert plans[1].time == pytest.approx(1.0, abs=3.0)


def test_a_restart_just_after_a_plan_was_carried_out_is_planned_for_in_its_own_time_base(
    running, monkeypatch
):
    # The test above failed 2 in 10 under load: the restart came between the plan's adoption
    # (visible in the status) and the period's bookkeeping, which then set the period's start
    # back to the old clock's 1000 s, and no plan came until the new clock passed it.
    daemon, _, log = running()
    adopt = daemon._adopt
    restarted = []

    def adopted_then_restarted(*args, **kwargs):
        answer = adopt(*args, **kwargs)
        if not restarted:
            restarted.append(True)
            at(daemon, 1.0)  # the simulator restarted
        return answer

    monkeypatch.setattr(daemon, "_adopt", adopted_then_restarted)
    at(daemon, 1000.0)
    assert wait_for(lambda: restarted and plan_of(daemon) is not None, timeout_s=10.0)
    assert wait_for(lambda: plan_of(daemon).time < 100.0, timeout_s=10.0)
    plans = [plan for plan in log.plans() if plan.mode == "horizon"]
    assert [plan.reason for plan in plans][:2] == ["first plan", "period"]
    assert plans[1].time == pytest.approx(1.0, abs=3.0)


def test_status_shows_the_mode_each_vessels_place_on_its_path_and_its_target(running):
    daemon, vessels, _ = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(len(v.targets) >= 2 for v in vessels.values()), timeout_s=10.0)
    status = daemon.status()
    assert status.mode == "horizon"
    for vessel in status.vessels:
        assert vessel.mission == "following"
        assert vessel.off_path_m is not None and vessel.off_path_m < 30.0
        assert vessel.path_east is not None and vessel.target_east is not None
    assert status.policy is not None and status.policy.startswith("holding; the next path in ")
    assert 0.0 <= float(status.policy.split()[-2]) <= HORIZON["horizon"]["period_s"]


def test_an_operator_replan_and_a_dry_run_plan_paths_too(running):
    daemon, _, log = running()
    at(daemon, 0.0)
    assert wait_for(lambda: plan_of(daemon) is not None, timeout_s=10.0)
    first = plan_of(daemon)
    dry = daemon.request_replan(ReplanRequest(reason="look", dry_run=True))
    assert isinstance(dry, FormationPlan) and dry.paths is not None and "dry run" in dry.reason
    assert plan_of(daemon).plan_id == first.plan_id
    now = daemon.request_replan(ReplanRequest(reason="now"))
    assert isinstance(now, FormationPlan) and now.reason == "operator: now"
    assert plan_of(daemon).plan_id == now.plan_id
    assert dry.plan_id in [plan.plan_id for plan in log.plans()]


def test_one_vessel_is_planned_alone_in_horizon_mode_and_refused_in_static(running):
    data = config_data(planner=HORIZON, tracker={"process_noise": 0.01})
    data["vessels"] = data["vessels"][:1]
    data["targets"] = data["targets"][:1]
    vessel = FakeGuidedVessel("asv1", -20.0, -70.0)
    daemon, _, _ = running(parse_config(data), {"asv1": vessel})
    at(daemon, 0.0, {"auv1": TARGETS["auv1"]})
    assert wait_for(lambda: vessel.speeds, timeout_s=10.0)
    assert [path.vessel for path in plan_of(daemon).paths] == ["asv1"]
    data["planner"] = {"mode": "static"}
    with pytest.raises(ConfigError, match="vessels: a static formation needs at least 2 vessels"):
        parse_config(data)


def test_a_lost_vessel_is_planned_without_and_driven_again_when_back(running):
    daemon, vessels, _ = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    assert wait_for(lambda: mission_of(daemon, "asv3") == "following")  # a status while online
    vessels["asv3"].link = LinkState.LOST
    at(daemon, 2.0)
    assert wait_for(lambda: len(plan_of(daemon).paths) == 2, timeout_s=10.0)
    assert plan_of(daemon).reason == "fleet changed: lost asv3"
    # The plan is the plan (status) a moment before it is logged and dispatched: asv3 released;
    # its status says what the boat last said, not what its worker does since
    assert wait_for(lambda: daemon._workers["asv3"].doing() == "idle")
    assert mission_of(daemon, "asv3") == "last heard: following"
    sent = len(vessels["asv3"].targets)
    vessels["asv3"].link = LinkState.ONLINE
    at(daemon, 4.0)
    assert wait_for(lambda: len(plan_of(daemon).paths) == 3, timeout_s=10.0)
    assert plan_of(daemon).reason == "fleet changed: back asv3"
    assert wait_for(lambda: len(vessels["asv3"].targets) > sent, timeout_s=10.0)
    assert vessels["asv3"].engaged == 1  # still in GUIDED: it goes on along its new path


def test_a_vessel_its_operator_took_out_of_guided_is_left_alone_until_an_operator_replan(running):
    daemon, vessels, _ = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    vessels["asv2"].mode = "HOLD"
    sent = len(vessels["asv2"].targets)
    for time_s in (5.0, 10.0, 15.0, 20.0):  # two period plans
        at(daemon, time_s)
        time.sleep(0.3)
    assert wait_for(lambda: plan_of(daemon).time >= 20.0, timeout_s=10.0)
    assert vessels["asv2"].mode == "HOLD" and vessels["asv2"].engaged == 1
    assert len(vessels["asv2"].targets) == sent  # nothing streamed to it
    assert {v.vessel: v.mission for v in daemon.status().vessels}["asv2"] == "stopped in HOLD"
    assert len(vessels["asv1"].targets) > 3  # the others go on
    daemon.request_replan(ReplanRequest(reason="take asv2 back"))
    assert wait_for(lambda: vessels["asv2"].engaged == 2, timeout_s=10.0)
    assert vessels["asv2"].mode == "GUIDED"


def test_a_vessel_that_rebooted_is_engaged_again_without_an_operator(running):
    # The field report's restarted simulator: every boat came back in MANUAL, disarmed, and was
    # left there as if its operator had taken it out of GUIDED.
    daemon, vessels, _ = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    vessels["asv2"].reboot()
    vessels["asv3"].mode = "HOLD"  # its operator's: left alone
    for time_s in (5.0, 10.0, 15.0):
        at(daemon, time_s)
        time.sleep(0.3)
    assert wait_for(lambda: vessels["asv2"].engaged == 2, timeout_s=10.0)
    assert vessels["asv2"].mode == "GUIDED" and vessels["asv2"].armed
    assert wait_for(lambda: plan_of(daemon).time >= 10.0, timeout_s=10.0)  # a period plan came
    assert vessels["asv3"].mode == "HOLD" and vessels["asv3"].engaged == 1


def test_a_vessel_that_rebooted_during_a_pause_shows_it_waits_for_the_resume(running):
    daemon, vessels, _ = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    daemon.pause("test")
    vessels["asv2"].reboot()

    def missions():
        return {v.vessel: v.mission for v in daemon.status().vessels}

    assert wait_for(lambda: missions()["asv2"] == "paused", timeout_s=5.0)
    assert missions()["asv1"] == "following" and vessels["asv2"].mode == "MANUAL"
    daemon.resume("test")
    assert wait_for(lambda: vessels["asv2"].engaged == 2, timeout_s=10.0)
    assert wait_for(lambda: missions()["asv2"] == "following", timeout_s=5.0)


def test_hold_stops_every_vessel_in_guided_and_resume_puts_them_back_on_their_paths(running):
    daemon, vessels, log = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    plans = len(log.plans())
    reply = daemon.hold("test")
    assert reply.paused and reply.vessels == dict.fromkeys(vessels, "ok")
    sent = {vessel_id: len(v.targets) for vessel_id, v in vessels.items()}
    for time_s in (5.0, 10.0, 15.0, 20.0):  # two periods: no plan, nothing streamed
        at(daemon, time_s)
        time.sleep(0.3)
    assert len(log.plans()) == plans
    assert all(v.mode == "HOLD" and v.engaged == 1 for v in vessels.values())
    assert {vessel_id: len(v.targets) for vessel_id, v in vessels.items()} == sent
    assert not daemon.resume("test").paused
    assert wait_for(lambda: all(v.engaged == 2 for v in vessels.values()), timeout_s=10.0)
    assert all(v.mode == "GUIDED" for v in vessels.values())


def test_a_hold_during_the_engagement_of_guided_is_not_undone_by_it(running):
    class SlowToArm(FakeGuidedVessel):
        """Takes a second to arm and switch to GUIDED, as a boat over a slow link may."""

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.engaging = threading.Event()

        def engage_guided(self, *, timeout_s):
            self.engaging.set()
            time.sleep(1.0)
            super().engage_guided(timeout_s=timeout_s)

    vessels = {v: SlowToArm(v, *position) for v, position in STARTS.items()}
    daemon, _, _ = running(vessels=vessels)
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.engaging.is_set() for v in vessels.values()), timeout_s=10.0)
    assert daemon.hold("test").vessels == dict.fromkeys(vessels, "ok")
    assert not wait_for(lambda: any(v.mode != "HOLD" for v in vessels.values()), timeout_s=1.5)
    assert not daemon.resume("test").paused
    assert wait_for(lambda: all(v.mode == "GUIDED" and v.speeds for v in vessels.values()), 15.0)


def test_a_vessel_that_refuses_guided_is_retried_then_shown_failed(running):
    class Refusing(FakeGuidedVessel):
        def engage_guided(self, *, timeout_s):
            raise VesselError("MAV_RESULT_DENIED", "vessel answered MAV_CMD_DO_SET_MODE")

    vessels = guided_fleet()
    vessels["asv2"] = Refusing("asv2", 0.0, -80.0)
    daemon, _, log = running(vessels=vessels)
    at(daemon, 0.0)
    assert wait_for(
        lambda: {v.vessel: v.mission for v in daemon.status().vessels}["asv2"] == "failed",
        timeout_s=10.0,
    )
    plan = plan_of(daemon)
    attempts = [u for u in log.uploads(plan.plan_id) if u.vessel == "asv2"]
    assert len(attempts) == 4 and {u.result for u in attempts} == {"MAV_RESULT_DENIED"}


def test_mission_execution_uploads_each_path_as_waypoints_with_their_speeds(running):
    vessels = fleet()
    daemon, _, _ = running(horizon_config(execution="mission"), vessels)
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.starts for v in vessels.values()), timeout_s=10.0)
    plan = plan_of(daemon)
    for path in plan.paths:
        items = vessels[path.vessel].uploads[-1]
        # a waypoint "here" (0, 0), then each leg's speed and waypoint, then the loiter
        assert [item.command for item in items] == [16] + [178, 16] * 6 + [17]
        assert (items[0].x, items[0].y) == (0, 0)
        waypoints = np.array([(item.lat, item.lon) for item in items[2:-1:2]])
        planned = np.array([(p.lat, p.lon) for p in path.points[1:]])
        np.testing.assert_allclose(waypoints, planned, atol=1e-7)
    # the worker takes the mission as held just after the start command returns
    assert wait_for(
        lambda: {v.mission for v in daemon.status().vessels} <= {"on path", "started"},
        timeout_s=5.0,
    )


def test_the_daemon_the_solver_and_plan_plan_one_path_within_what_a_boat_follows(tmp_path):
    # `survey` as `mission-planner demo` gives it to the daemon, the policy study to the solver
    # (the vessels' own limits) and `plan` plans it: one rule of path limits for all three.
    _, scenario = load_named_scenario("survey")
    config = parse_config(
        {
            "datum": scenario.datum.model_dump(),
            "noise": scenario.noise.model_dump(),
            "planner": {
                **scenario.planner.model_dump(exclude_none=True),
                "horizon": {**scenario.planner.horizon.model_dump(), "execution": "mission"},
            },
            "tracker": {
                "ping_interval": scenario.sim.ping_interval,
                "process_noise": scenario.ekf.process_noise,
            },
            "targets": [{"id": t.id, "weight": t.weight} for t in scenario.targets],
            "vessels": [
                {
                    "id": v.id,
                    "sysid": v.sysid,
                    "max_speed": v.max_speed,
                    "connection": f"udpout:127.0.0.1:{14561 + index}",
                }
                for index, v in enumerate(scenario.vessels)
            ],
        }
    )
    vessels = {
        v.id: FakeVessel(v.id, v.east, v.north, heading_deg=v.heading) for v in scenario.vessels
    }
    estimates = scenario_estimates(scenario)
    log = PlanLog(tmp_path / "plans.sqlite")
    # A clock that stands still: the plan is made for the estimates' time, t = 0, as plan's.
    daemon = PlannerDaemon(config, vessels, log, clock=lambda: 0.0)
    daemon.start()
    try:
        daemon.ingest_clock(clock_payload(0.0))
        for estimate in estimates:
            daemon.ingest_estimate(
                keys.target_estimate("auvloc", estimate.target), encode(estimate)
            )
        assert wait_for(lambda: all(v.uploads for v in vessels.values()), timeout_s=20.0)
        plan = plan_of(daemon)
    finally:
        daemon.stop(5.0)
        log.close()
    assert plan.time == 0.0 and plan.reason == "first plan"
    paths = np.array([[[p.east, p.north] for p in path.points] for path in plan.paths])
    solved = answer(
        SolveRequest(
            kind="horizon",
            datum=scenario.datum,
            noise=scenario.noise,
            planner=scenario.planner,
            process_noise=scenario.ekf.process_noise,
            ping_interval=scenario.sim.ping_interval,
            weights=[t.weight for t in scenario.targets],
            cases=[
                SolveCase(
                    time=0.0,
                    estimates=estimates,
                    vessels=[
                        SolveVessel(
                            id=v.id,
                            east=v.east,
                            north=v.north,
                            heading=v.heading,
                            max_speed=v.max_speed,
                            max_turn_rate=v.max_turn_rate,
                        )
                        for v in scenario.vessels
                    ],
                )
            ],
        )
    ).outcomes[0]
    assert solved.plan is not None and solved.plan.paths is not None
    solver_paths = np.array(
        [[[p.east, p.north] for p in path.points] for path in solved.plan.paths]
    )
    np.testing.assert_allclose(solver_paths, paths, atol=1e-6)
    np.testing.assert_allclose(plan_scenario_horizon(scenario).paths, paths, atol=1e-6)
    # 0.8 of the boats' 2.5 m/s.
    assert leg_speeds(paths, 10.0).max() == pytest.approx(2.0, abs=1e-6)
    for vessel in vessels.values():
        speeds = [item.param2 for item in vessel.uploads[-1] if item.command == 178]
        assert max(speeds) <= 2.0 + 1e-6  # DO_CHANGE_SPEED, under the boats' 2.5 m/s


def test_the_simulators_pace_is_measured_over_a_second_not_between_two_samples_of_a_burst(
    tmp_path,
):
    """Streamed targets and the place on a path are timed by the simulator's clock carried
    forward between samples; two samples of one burst must not make 20x look like 1000x."""
    now = [0.0]
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(horizon_config(), guided_fleet(), log, clock=lambda: now[0])
    try:
        for sample in range(62):  # at 20x: 0.5 sim s every 25 ms, come in pairs 1 ms apart
            now[0] = 0.05 * (sample // 2) + 0.001 * (sample % 2)
            daemon.ingest_clock(clock_payload(0.5 * sample))
        now[0] += 0.1
        assert daemon._reference_time(now[0]) == pytest.approx(30.5 + 20.0 * 0.1, abs=0.5)
        daemon.ingest_clock(clock_payload(1.0))  # the simulator restarted
        assert daemon._reference_time(now[0] + 1.0) == pytest.approx(2.0)
    finally:
        log.close()


def test_paths_whose_solve_a_hold_overtook_are_not_driven_nor_resumed(running, monkeypatch):
    # A horizon solve of ten vessels takes seconds: an operator's hold often lands in one.
    daemon, vessels, log = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    first = plan_of(daemon)
    undo = during_the_solve(monkeypatch, "solve_horizon", lambda: daemon.hold("operator"))
    at(daemon, 10.0)  # the period's plan
    assert wait_for(lambda: len(log.plans()) == 2, timeout_s=10.0)
    overtaken = log.plans()[-1]
    assert overtaken.reason == "period (paused meanwhile: not carried out)"
    assert plan_of(daemon).plan_id == first.plan_id
    assert log.last_plan().plan_id == first.plan_id
    assert all(v.mode == "HOLD" for v in vessels.values())

    undo()
    # Back on the paths held, and the period's plan: at once if the period is over by then (its
    # plan was not carried out), else when the clock moves on (make check: both happen).
    daemon.resume("test")
    at(daemon, 12.0)
    assert wait_for(
        lambda: plan_of(daemon).plan_id not in (first.plan_id, overtaken.plan_id), timeout_s=10.0
    )
    assert plan_of(daemon).reason == "period"
    assert wait_for(lambda: all(v.engaged >= 2 for v in vessels.values()), timeout_s=10.0)
    assert overtaken.plan_id not in {u.plan_id for u in log.uploads()}  # never driven


def test_a_shutdown_does_not_wait_for_the_solve_in_progress(running, monkeypatch):
    # The soak's: a SIGTERM at load 10 waited 20 s for a horizon solve (docker's grace is 10 s).
    daemon, vessels, log = running()
    at(daemon, 0.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    first = plan_of(daemon)
    solve = daemon_module.solve_horizon
    stopper = threading.Thread(target=daemon.stop, args=(5.0,))
    ended = []

    def sigterm_in_the_solve(*args, should_stop=lambda: False, **kwargs):
        def asked() -> bool:
            if stopper.ident is None:
                stopper.start()  # at the solve's first evaluation
                assert wait_for(daemon._stop.is_set)
            return should_stop()

        try:
            answer = solve(*args, should_stop=asked, **kwargs)
        except SolveStoppedError:
            ended.append("stopped")
            raise
        ended.append("solved")
        return answer

    monkeypatch.setattr(daemon_module, "solve_horizon", sigterm_in_the_solve)
    at(daemon, 10.0)  # the period's plan
    assert wait_for(lambda: stopper.ident is not None)
    stopper.join(10.0)
    assert ended == ["stopped"]
    assert [plan.plan_id for plan in log.plans()] == [first.plan_id]  # none made, none logged
    assert all(v.engaged == 1 for v in vessels.values())


def test_paths_solved_across_a_restart_of_the_simulator_are_not_driven(running, monkeypatch):
    # The soak run's: a 3.5 s solve asked for at the old clock's 755 s ended after the restart;
    # adopted, its paths began 700 s in the new clock's future and no period plan came for as
    # long ("holding; the next path in 703 s"), the 120 s paths ran out and the boats stopped.
    daemon, vessels, log = running()
    at(daemon, 1000.0)
    assert wait_for(lambda: all(v.speeds for v in vessels.values()), timeout_s=10.0)
    first = plan_of(daemon)
    # the simulator restarts meanwhile
    undo = during_the_solve(monkeypatch, "solve_horizon", lambda: at(daemon, 1.0))
    at(daemon, 1010.0)  # the period's plan, asked for in the old time base
    assert wait_for(lambda: len(log.plans()) == 2, timeout_s=10.0)
    assert log.plans()[1].reason == "period (clock restarted meanwhile: not carried out)"
    undo()
    at(daemon, 2.0)
    assert wait_for(lambda: plan_of(daemon).plan_id != first.plan_id, timeout_s=10.0)
    assert plan_of(daemon).time < 100.0  # in the new clock's time base
