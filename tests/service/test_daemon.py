"""The planner daemon's core against scripted vessels and published estimates (no sockets)."""

import json
import logging
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from mission_planner.service.config import parse_config
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.planlog import PlanLog
from protocol.geo import enu2geodetic
from protocol.messages import (
    FormationPlan,
    PathPoint,
    ReplanError,
    ReplanRequest,
    VesselPath,
)
from protocol.vocabulary import LinkState
from tests.support.net import wait_for

from .fakes import (
    DATUM,
    TARGETS,
    config_data,
    during_the_solve,
    estimate_payload,
    fleet,
    make_config,
)


@pytest.fixture
def running(tmp_path):
    """A daemon over three scripted vessels; yields (daemon, vessels, log) and stops it."""
    started = []

    def launch(config=None, vessels=None, log_path=tmp_path / "plans.sqlite"):
        vessels = vessels or fleet()
        log = PlanLog(log_path)
        daemon = PlannerDaemon(config or make_config(), vessels, log)
        daemon.start()
        started.append((daemon, log))
        return daemon, vessels, log

    yield launch
    for daemon, log in started:
        daemon.stop(5.0)
        log.close()


def publish_all(daemon, targets=TARGETS, time_s=0.0, **options):
    for target, (east, north) in targets.items():
        daemon.ingest_estimate(*estimate_payload(target, east, north, time_s=time_s, **options))


def current_plan(daemon):
    return daemon.status().plan


def test_first_plan_when_every_target_has_an_estimate(running):
    daemon, vessels, log = running()
    daemon.ingest_estimate(*estimate_payload("auv1", -20.0, -20.0))
    daemon.step()
    assert current_plan(daemon) is None
    assert "waiting" in daemon.status().state
    publish_all(daemon)
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))
    plan = current_plan(daemon)
    assert plan.reason == "first plan"
    assert plan.objective == pytest.approx(7.3654, abs=1e-3)
    for slot in plan.slots:
        waypoint, loiter = vessels[slot.vessel].uploads[-1]
        assert (waypoint.lat, waypoint.lon) == pytest.approx((slot.lat, slot.lon), abs=1e-7)
        assert loiter.command == 17
    assert wait_for(lambda: all(v.starts == 1 for v in vessels.values()))
    assert [p.plan_id for p in log.plans()] == [plan.plan_id]
    assert wait_for(
        lambda: (
            sorted(u.vessel for u in log.uploads(plan.plan_id) if u.result == "ok")
            == ["asv1", "asv2", "asv3"]
        )
    )


def test_operator_replan_and_dry_run(running):
    daemon, vessels, log = running()
    publish_all(daemon)
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))
    first = current_plan(daemon)
    dry = daemon.request_replan(ReplanRequest(reason="look", dry_run=True))
    assert isinstance(dry, FormationPlan)
    assert "dry run" in dry.reason
    assert current_plan(daemon).plan_id == first.plan_id
    assert all(len(v.uploads) == 1 for v in vessels.values())
    answer = daemon.request_replan(ReplanRequest(reason="check"))
    assert isinstance(answer, FormationPlan)
    assert answer.reason == "operator: check"
    assert wait_for(lambda: all(len(v.uploads) == 2 for v in vessels.values()))
    assert current_plan(daemon).plan_id == answer.plan_id
    assert log.last_plan().plan_id == answer.plan_id


def test_operator_replan_without_estimates_says_why(running):
    daemon, _, _ = running()
    answer = daemon.request_replan(ReplanRequest(reason="now"), timeout_s=5.0)
    assert isinstance(answer, ReplanError)
    assert "no estimate of auv1, auv2, auv3" in answer.error


def test_drift_triggers_a_replan_and_small_noise_does_not(running):
    daemon, vessels, _ = running()
    publish_all(daemon)
    assert wait_for(lambda: current_plan(daemon) is not None)
    first = current_plan(daemon)
    rng = np.random.default_rng(5)
    for second in range(1, 30):
        jittered = {
            t: (e + rng.normal(0, 0.3), n + rng.normal(0, 0.3)) for t, (e, n) in TARGETS.items()
        }
        publish_all(daemon, jittered, time_s=float(second))
        daemon.step()
    assert current_plan(daemon).plan_id == first.plan_id
    assert daemon.status().replans == 1
    moved = {**TARGETS, "auv3": (5.0, 85.0)}  # 60 m north in 31 s: an AUV at 1.9 m/s
    publish_all(daemon, moved, time_s=60.0)
    assert wait_for(lambda: current_plan(daemon).plan_id != first.plan_id)
    second = current_plan(daemon)
    assert second.reason.startswith("drift")
    assert wait_for(lambda: all(len(v.uploads) == 2 for v in vessels.values()))


def test_min_interval_holds_back_a_second_drift_replan(running):
    daemon, _, _ = running(make_config(policy={"min_interval_s": 100.0}))
    publish_all(daemon)
    assert wait_for(lambda: current_plan(daemon) is not None)
    # The plan's floor is measured before auv3 moves, as it is when targets move continuously;
    # on a loaded machine the loop's own turn could otherwise come after the move.
    daemon.step()
    publish_all(daemon, {**TARGETS, "auv3": (5.0, 85.0)}, time_s=40.0)  # 1.5 m/s
    assert wait_for(lambda: current_plan(daemon).reason.startswith("drift"))
    drifted = current_plan(daemon).plan_id
    daemon.step()  # drift measured against the new plan re-arms the trigger before auv1 moves
    publish_all(daemon, {**TARGETS, "auv3": (5.0, 85.0), "auv1": (-90.0, -20.0)}, time_s=80.0)
    for _ in range(5):
        daemon.step()
    assert current_plan(daemon).plan_id == drifted
    publish_all(daemon, {**TARGETS, "auv3": (5.0, 85.0), "auv1": (-90.0, -20.0)}, time_s=200.0)
    assert wait_for(lambda: current_plan(daemon).plan_id != drifted)


def test_a_vessel_lost_and_back(running):
    daemon, vessels, _ = running()
    publish_all(daemon)
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))
    vessels["asv2"].link = LinkState.LOST
    assert wait_for(lambda: [s.vessel for s in current_plan(daemon).slots] == ["asv1", "asv3"])
    assert "lost asv2" in current_plan(daemon).reason
    # what a boat nobody hears last said is not what it does now: marked so
    missions = {v.vessel: v.mission for v in daemon.status().vessels}
    assert missions["asv2"].startswith("last heard: ")
    assert not missions["asv1"].startswith("last heard")
    vessels["asv2"].link = LinkState.ONLINE
    assert wait_for(lambda: len(current_plan(daemon).slots) == 3)
    assert "back asv2" in current_plan(daemon).reason
    assert wait_for(lambda: len(vessels["asv2"].uploads) == 2)


def test_a_lost_vessel_says_what_it_last_reported(running):
    # The explorer's asv3 and asv7, on station, then lost: 'last heard: started' once the fleet
    # was re-placed without them (the worker's word for the old plan), 'last heard: waiting for
    # link' while a plan waited for them; neither was said by the boat.
    daemon, vessels, _ = running()
    publish_all(daemon)
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))
    slot = {s.vessel: s for s in current_plan(daemon).slots}["asv2"]
    asv2 = vessels["asv2"]
    asv2.lat, asv2.lon, asv2.current = slot.lat, slot.lon, 1  # on its loiter, at its slot

    def mission() -> str:
        return {v.vessel: v.mission for v in daemon.status().vessels}["asv2"]

    assert mission() == "on station"
    asv2.link = LinkState.LOST
    assert wait_for(lambda: "lost asv2" in current_plan(daemon).reason)
    assert mission() == "last heard: on station"
    asv2.link = LinkState.ONLINE
    assert wait_for(lambda: "back asv2" in current_plan(daemon).reason)
    assert wait_for(lambda: not mission().startswith("last heard"))


def placed_then_stopped(running, log_path):
    """A daemon that planned and uploaded to every vessel, then stopped: (its plan, vessels)."""
    daemon, vessels, log = running(log_path=log_path)
    publish_all(daemon)
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))
    plan = current_plan(daemon)
    daemon.stop(5.0)
    log.close()
    return plan, vessels


def test_a_plan_still_being_solved_when_the_planner_stops_is_not_carried_out(
    running, tmp_path, monkeypatch
):
    plan, vessels = placed_then_stopped(running, tmp_path / "a.sqlite")
    daemon, vessels, log = running(vessels=vessels, log_path=tmp_path / "a.sqlite")
    publish_all(daemon)
    stopper = threading.Thread(target=daemon.stop, args=(5.0,))

    def sigterm() -> None:  # while the loop solves
        stopper.start()
        assert wait_for(daemon._stop.is_set)

    during_the_solve(monkeypatch, "replan", sigterm)
    uploads = {vessel_id: len(vessel.uploads) for vessel_id, vessel in vessels.items()}
    vessels["asv3"].link = LinkState.LOST  # a fleet change: the loop re-places at once
    assert wait_for(lambda: stopper.ident is not None)
    stopper.join(10.0)
    overtaken = log.plans()[-1]
    assert overtaken.reason == "fleet changed: lost asv3 (shutting down meanwhile: not carried out)"
    assert log.last_plan().plan_id == plan.plan_id  # the one a restart resumes: the vessels' own
    assert {vessel_id: len(vessel.uploads) for vessel_id, vessel in vessels.items()} == uploads


def test_restart_resumes_without_uploading_again(running, tmp_path):
    plan, vessels = placed_then_stopped(running, tmp_path / "a.sqlite")
    again, same_vessels, again_log = running(vessels=vessels, log_path=tmp_path / "a.sqlite")
    assert wait_for(lambda: all(v.downloads == 1 for v in same_vessels.values()))
    assert wait_for(
        lambda: (
            sorted(u.vessel for u in again_log.uploads(plan.plan_id) if u.result == "already_held")
            == ["asv1", "asv2", "asv3"]
        )
    )
    publish_all(again)
    for _ in range(3):
        again.step()
    assert all(len(v.uploads) == 1 for v in same_vessels.values())
    assert current_plan(again).plan_id == plan.plan_id


def test_restart_waits_out_a_denied_download_and_does_not_upload_a_held_mission(running, tmp_path):
    # An upload open on the vessel (ArduPilot keeps one 8 s after its last item, whatever a
    # cancel says) makes it deny downloads: the check is tried again, not taken as "not held".
    plan, vessels = placed_then_stopped(running, tmp_path / "a.sqlite")
    vessels["asv2"].downloads_denied = 2
    _, same_vessels, again_log = running(vessels=vessels, log_path=tmp_path / "a.sqlite")
    assert wait_for(
        lambda: (
            sorted(u.vessel for u in again_log.uploads(plan.plan_id) if u.result == "already_held")
            == ["asv1", "asv2", "asv3"]
        ),
        timeout_s=10.0,
    )
    assert same_vessels["asv2"].downloads == 3
    assert all(len(v.uploads) == 1 for v in same_vessels.values())


def other_targets(data):
    data["targets"] = data["targets"][:1]


def other_datum(data):
    data["datum"] = {"lat": 47.01, "lon": 8.0}


def horizon_plan_logged(path, plan):
    """The log's last plan made a horizon plan, as a daemon of the config in horizon mode would
    have left it (the operator then switched the config to static and kept the log)."""
    paths = [
        VesselPath(
            vessel=slot.vessel,
            points=[PathPoint(t=0.0, east=slot.east, north=slot.north, lat=slot.lat, lon=slot.lon)],
        )
        for slot in plan.slots
    ]
    horizon = plan.model_copy(update={"plan_id": "fa0b3c024877", "mode": "horizon", "paths": paths})
    log = PlanLog(path)
    log.record_plan(horizon, {})
    log.close()
    return horizon


@pytest.mark.parametrize(
    ("change", "why"),
    [
        (other_targets, "it was made for targets auv1, auv2, auv3, not the config's"),
        (other_datum, "it was made around another datum"),
        (None, "it is a horizon plan, and this config plans static formations"),
    ],
    ids=["other-targets", "other-datum", "other-mode"],
)
def test_a_logged_plan_for_another_config_is_not_resumed(running, tmp_path, caplog, change, why):
    plan, vessels = placed_then_stopped(running, tmp_path / "c.sqlite")
    data = config_data()
    if change is None:
        plan = horizon_plan_logged(tmp_path / "c.sqlite", plan)
    else:
        change(data)
    again, same_vessels, _ = running(
        config=parse_config(data), vessels=vessels, log_path=tmp_path / "c.sqlite"
    )
    assert current_plan(again) is None  # planned afresh, once its targets' estimates come
    assert f"not resuming plan {plan.plan_id} from the plan log: {why}" in caplog.text
    assert all(v.downloads == 0 and len(v.uploads) == 1 for v in same_vessels.values())


def test_restart_uploads_to_a_vessel_that_lost_its_mission(running, tmp_path):
    _, vessels = placed_then_stopped(running, tmp_path / "b.sqlite")
    vessels["asv1"].mission = []
    _, same_vessels, _ = running(vessels=vessels, log_path=tmp_path / "b.sqlite")
    assert wait_for(lambda: len(same_vessels["asv1"].uploads) == 2)
    assert len(same_vessels["asv2"].uploads) == 1


def test_a_shutdown_during_the_check_of_a_resumed_mission_begins_no_upload(running, tmp_path):
    # A boat that answers slowly (or not at all: a wrong signing key) is checked after a restart;
    # SIGTERM comes meanwhile. The upload after the check would outlast docker's 10 s grace.
    _, vessels = placed_then_stopped(running, tmp_path / "c.sqlite")
    vessels["asv1"].mission = []
    checking = threading.Event()
    slow_download = vessels["asv1"].download_mission

    def download_mission(*, timeout_s):
        checking.set()
        time.sleep(1.0)
        return slow_download(timeout_s=timeout_s)

    vessels["asv1"].download_mission = download_mission
    daemon, _, log = running(vessels=vessels, log_path=tmp_path / "c.sqlite")
    assert checking.wait(10.0)
    daemon.stop(10.0)
    assert len(vessels["asv1"].uploads) == 1  # the first daemon's only
    assert [u.result for u in log.uploads() if u.vessel == "asv1"][-1] == "stopped"


def test_a_failing_vessels_last_error_stays_while_it_is_tried_again(running):
    vessels = fleet()
    vessels["asv2"].failures = 2
    vessels["asv2"].upload_delay_s = 0.5  # the next attempt takes a while, as over a radio
    daemon, _, _ = running(vessels=vessels)
    publish_all(daemon)
    assert wait_for(lambda: vessel_status(daemon, "asv2").mission.startswith("retrying"))
    assert wait_for(lambda: vessel_status(daemon, "asv2").mission == "uploading")
    assert "MAV_MISSION_DENIED" in vessel_status(daemon, "asv2").last_error
    assert wait_for(lambda: len(vessels["asv2"].uploads) == 1, timeout_s=10.0)
    assert wait_for(lambda: vessel_status(daemon, "asv2").last_error is None)


def test_failing_vessel_is_retried_with_backoff_and_shows_in_status(running):
    vessels = fleet()
    vessels["asv3"].failures = 2
    daemon, _, log = running(vessels=vessels)
    publish_all(daemon)
    assert wait_for(lambda: vessels["asv3"].uploads)
    plan = current_plan(daemon)
    results = [u.result for u in log.uploads(plan.plan_id) if u.vessel == "asv3"]
    assert results == ["MAV_MISSION_DENIED", "MAV_MISSION_DENIED", "ok"]
    assert [u.attempt for u in log.uploads(plan.plan_id) if u.vessel == "asv3"] == [1, 2, 3]


def test_vessel_that_keeps_failing_is_reported(running):
    vessels = fleet()
    vessels["asv1"].failures = 100
    daemon, _, _ = running(vessels=vessels)
    publish_all(daemon)
    assert wait_for(
        lambda: next(v for v in daemon.status().vessels if v.vessel == "asv1").mission == "failed"
    )
    status = next(v for v in daemon.status().vessels if v.vessel == "asv1")
    assert "MAV_MISSION_DENIED" in status.last_error


def test_a_retry_counts_down_and_waits_out_a_pause(running):
    vessels = fleet()
    vessels["asv1"].failures = 1
    config = make_config(execution={"backoff_initial_s": 30.0, "backoff_max_s": 60.0})
    daemon, _, _ = running(config, vessels)
    publish_all(daemon)
    assert wait_for(lambda: vessel_status(daemon, "asv1").mission.startswith("retrying in"))
    first = float(vessel_status(daemon, "asv1").mission.split()[2])
    assert wait_for(lambda: float(vessel_status(daemon, "asv1").mission.split()[2]) < first - 0.5)
    daemon.pause("test")
    assert vessel_status(daemon, "asv1").mission == "retrying after the pause"
    daemon.resume("test")
    assert vessel_status(daemon, "asv1").mission.startswith("retrying in")


def test_moving_targets_are_planned_where_they_will_be(running):
    daemon, _, _ = running()
    publish_all(daemon, ve=1.0, vn=0.0)
    assert wait_for(lambda: current_plan(daemon) is not None)
    plan = current_plan(daemon)
    for bound in plan.targets:
        assert bound.east > TARGETS[bound.id][0] + 10.0
        assert bound.north == pytest.approx(TARGETS[bound.id][1])


BAD = [
    ("not_json", "auvloc/targets/auv1/estimate", b"{oops"),
    ("schema", "auvloc/targets/auv1/estimate", b'{"schema": 9}'),
    ("non_finite", "auvloc/targets/auv1/estimate", b'{"schema": 1, "target": "auv1", "time": NaN}'),
    ("unknown_target", "auvloc/targets/auv9/estimate", b"{}"),
    ("bad_key", "elsewhere/targets/auv1/estimate", b"{}"),
    ("oversize", "auvloc/targets/auv1/estimate", b" " * 100_000),
]


@pytest.mark.parametrize(("cause", "key", "payload"), list(BAD), ids=[b[0] for b in BAD])
def test_bad_input_is_counted_per_cause_and_the_daemon_carries_on(running, cause, key, payload):
    daemon, vessels, _ = running()
    for _ in range(3):
        daemon.ingest_estimate(key, payload)
    rejected = daemon.status().rejected
    assert rejected.by_cause == {cause: 3}
    assert rejected.total == 3
    publish_all(daemon)
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))


def test_not_positive_definite_and_mismatched_estimates_are_refused(running):
    daemon, _, _ = running()
    key, payload = estimate_payload("auv1", 0.0, 0.0)
    document = json.loads(payload)
    document["covariance"] = [[1.0, 3.0], [3.0, 1.0]]
    daemon.ingest_estimate(key, json.dumps(document).encode())
    daemon.ingest_estimate("auvloc/targets/auv2/estimate", payload)
    assert daemon.status().rejected.by_cause == {"not_positive_definite": 1, "key_mismatch": 1}


def test_shutdown_finishes_the_transfer_in_flight_and_logs_it(running):
    vessels = fleet()
    for vessel in vessels.values():
        vessel.upload_delay_s = 0.5
    daemon, _, log = running(vessels=vessels)
    publish_all(daemon)
    assert wait_for(lambda: len(log.uploads()) == 3)
    daemon.stop(5.0)
    uploads = log.uploads()
    assert all(u.result == "ok" and u.ended_at is not None for u in uploads)
    assert all(len(v.uploads) == 1 for v in vessels.values())


def test_a_newer_plan_cancels_the_upload_in_flight_of_the_older_one(running):
    # A link cut mid-upload leaves the vessel's transfer given up and ours waiting out its
    # timeout: the plan made when the vessel is heard again must not wait behind it.
    vessels = fleet()
    vessels["asv2"].upload_delay_s = 30.0  # a transfer the vessel no longer answers
    daemon, _, log = running(vessels=vessels)
    publish_all(daemon)
    assert wait_for(lambda: vessels["asv2"].upload_begun.is_set())
    first = current_plan(daemon)
    vessels["asv2"].upload_delay_s = 0.0
    answer = daemon.request_replan(ReplanRequest(reason="check"))
    assert isinstance(answer, FormationPlan)
    assert wait_for(lambda: len(vessels["asv2"].uploads) == 1, timeout_s=5.0)
    assert vessels["asv2"].cancels == 1
    # the vessel holds the mission a moment before the worker logs the attempt's end
    assert wait_for(
        lambda: (
            [(u.plan_id, u.result) for u in log.uploads() if u.vessel == "asv2"]
            == [(first.plan_id, "superseded"), (answer.plan_id, "ok")]
        )
    )
    assert wait_for(lambda: vessel_status(daemon, "asv2").last_error is None)


def vessel_status(daemon, vessel_id):
    return next(v for v in daemon.status().vessels if v.vessel == vessel_id)


def put_at(vessel, east, north):
    lat, lon = enu2geodetic(east, north, DATUM)
    vessel.lat, vessel.lon = float(lat), float(lon)


def test_status_says_on_station_only_on_the_loiter_item_within_the_loiter_radius(running):
    daemon, vessels, _ = running()
    publish_all(daemon)
    assert wait_for(lambda: all(v.starts for v in vessels.values()))
    slot = next(s for s in current_plan(daemon).slots if s.vessel == "asv1")
    asv1 = vessels["asv1"]
    # the worker takes the mission as held just after the start command returns
    assert wait_for(lambda: vessel_status(daemon, "asv1").mission == "to slot", timeout_s=5.0)
    put_at(asv1, slot.east + 3.0, slot.north)
    assert vessel_status(daemon, "asv1").mission == "to slot"
    asv1.current = 1  # the loiter item: 3 m off is inside LOIT_RADIUS (2 m) plus GPS slack (3 m)
    assert vessel_status(daemon, "asv1").mission == "on station"
    put_at(asv1, slot.east + 19.0, slot.north)
    status = vessel_status(daemon, "asv1")
    assert status.mission == "off station"
    assert status.distance_to_slot == pytest.approx(19.0, abs=0.01)
    asv1.mode = "HOLD"
    assert vessel_status(daemon, "asv1").mission == "stopped in HOLD"


def test_a_vessel_that_lost_its_mission_shows_it_and_is_uploaded_to_again(running):
    daemon, vessels, log = running()
    publish_all(daemon)
    assert wait_for(lambda: all(len(v.uploads) == 1 for v in vessels.values()))
    plan = current_plan(daemon)
    vessels["asv2"].mission = []  # rebooted, or the simulator restarted: MISSION_CURRENT total 0
    vessels["asv2"].failures, vessels["asv2"].cause = 1, "TIMEOUT"
    assert wait_for(lambda: vessel_status(daemon, "asv2").mission in ("no mission", "uploading"))
    assert wait_for(lambda: len(vessels["asv2"].uploads) == 2, timeout_s=15.0)
    assert vessels["asv2"].mission == vessels["asv2"].uploads[0]
    assert vessels["asv2"].starts == 2
    results = [u.result for u in log.uploads(plan.plan_id) if u.vessel == "asv2"]
    assert results == ["ok", "TIMEOUT", "ok"]
    assert current_plan(daemon).plan_id == plan.plan_id  # the same plan, not a new one
    assert all(len(vessels[v].uploads) == 1 for v in ("asv1", "asv3"))


def test_a_mission_someone_else_replaced_is_found_by_download_and_uploaded_again(running):
    daemon, vessels, _ = running(make_config(execution={"verify_interval_s": 0.5}))
    publish_all(daemon)
    assert wait_for(lambda: all(len(v.uploads) == 1 for v in vessels.values()))
    ours = vessels["asv3"].mission
    elsewhere = [replace(item, x=item.x + 1000) for item in ours]  # same count, 11 m north
    vessels["asv3"].mission = elsewhere
    assert wait_for(lambda: len(vessels["asv3"].uploads) == 2, timeout_s=15.0)
    assert vessels["asv3"].mission == ours
    assert all(len(vessels[v].uploads) == 1 for v in ("asv1", "asv2"))


def test_status_says_why_the_planner_holds_and_that_it_waits_for_estimates_gone_stale(tmp_path):
    now = [1000.0]
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(make_config(), fleet(), log, clock=lambda: now[0])
    assert daemon.status().policy is None
    publish_all(daemon)
    daemon.step()
    assert daemon.status().policy == "first plan"
    daemon.step()
    assert daemon.status().policy == "holding"
    now[0] += 61.0  # estimate_timeout_s is 60 s: every estimate has gone stale
    daemon.step()
    status = daemon.status()
    log.close()
    assert status.state == "planning"  # it still has its plan
    assert status.policy == "waiting for estimates of auv1, auv2, auv3"


def test_an_operator_replan_that_timed_out_is_not_carried_out_later(tmp_path):
    # The loop busy with a long solve: the ask runs out before the loop takes it.
    vessels = fleet()
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(make_config(), vessels, log)
    publish_all(daemon)
    answer = daemon.request_replan(ReplanRequest(reason="now"), timeout_s=0.2)
    assert isinstance(answer, ReplanError)
    assert answer.error == "no plan within 0.2 s; nothing was changed"
    daemon.step()  # the loop comes round: the first plan of the policy, not the operator's
    reasons = [plan.reason for plan in log.plans()]
    log.close()
    assert reasons == ["first plan"]


def test_status_stamps_its_time_and_start_with_the_daemons_wall_clock(tmp_path):
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(make_config(), fleet(), log, wall_clock=lambda: 1_750_000_000.0)
    status = daemon.status()
    log.close()
    assert (status.time, status.started_at) == (1_750_000_000.0, 1_750_000_000.0)


def test_the_log_says_when_the_planner_starts_and_stops_waiting_for_its_vessels(running, caplog):
    # The simulator stopped: every vessel lost, and nothing in the log until they came back;
    # back with the missions they held, nothing was said at all (no plan, no upload).
    daemon, vessels, _ = running()
    publish_all(daemon)
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))

    def said(text: str) -> bool:
        return any(text in r.getMessage() for r in caplog.records)

    with caplog.at_level(logging.INFO, logger="auvloc.planner"):
        for vessel in vessels.values():
            vessel.link = LinkState.LOST
        assert wait_for(lambda: said("not replanning: waiting for vessels"))
        time.sleep(0.5)  # the loop goes round many times: said once
        for vessel in vessels.values():
            vessel.link = LinkState.ONLINE
        assert wait_for(lambda: said("no longer waiting"))
        time.sleep(0.5)
    waits = [r.getMessage() for r in caplog.records if "waiting" in r.getMessage()]
    assert waits == [
        "not replanning: waiting for vessels: 0 online, 2 needed",
        "no longer waiting for vessels: holding",
    ]
