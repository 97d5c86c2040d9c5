"""Pause, resume, hold and the commit of a dry run: in the daemon's core, and over zenoh through
the operator commands `mission-planner pause|resume|hold`."""

import json

import pytest
import zenoh
from typer.testing import CliRunner

from mission_planner.cli import app
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.node import PlannerNode
from mission_planner.service.planlog import PlanLog
from mission_planner.service.vessels import LinkState
from protocol.messages import FormationPlan, ReplanError, ReplanRequest
from protocol.zenoh_config import zenoh_config
from tests.support.net import free_port, wait_for

from .fakes import STARTS, TARGETS, during_the_solve, estimate_payload, fleet, make_config


@pytest.fixture
def placed(tmp_path):
    """A daemon whose three scripted vessels hold the first plan; (daemon, vessels, log)."""
    vessels = fleet()
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(make_config(), vessels, log)
    daemon.start()
    publish(daemon)
    assert wait_for(lambda: all(v.starts == 1 for v in vessels.values()))
    yield daemon, vessels, log
    daemon.stop(5.0)
    log.close()


def publish(daemon, targets=TARGETS, time_s=0.0):
    for target, (east, north) in targets.items():
        daemon.ingest_estimate(*estimate_payload(target, east, north, time_s=time_s))


def uploads(vessels):
    return {vessel_id: len(vessel.uploads) for vessel_id, vessel in vessels.items()}


def test_pause_holds_back_replans_and_uploads_until_resume(placed):
    daemon, vessels, log = placed
    before, plans = uploads(vessels), len(log.plans())
    assert daemon.pause("test").paused
    assert daemon.status().state == "paused" and daemon.status().paused
    vessels["asv3"].link = LinkState.LOST  # a fleet change: the planner would re-place at once
    for _ in range(10):
        daemon.step()
    assert len(log.plans()) == plans and uploads(vessels) == before
    answer = daemon.request_replan(ReplanRequest(reason="now"))
    assert isinstance(answer, ReplanError) and "paused" in answer.error
    dry = daemon.request_replan(ReplanRequest(reason="look", dry_run=True))
    assert isinstance(dry, FormationPlan)  # a dry run changes nothing: allowed
    assert uploads(vessels) == before

    assert not daemon.resume("test").paused
    assert wait_for(lambda: daemon.status().plan.reason == "fleet changed: lost asv3")
    assert wait_for(lambda: vessels["asv1"].uploads and len(vessels["asv1"].uploads) == 2)
    assert daemon.status().state == "planning"


def test_an_assignment_made_while_paused_is_uploaded_after_resume(placed):
    daemon, vessels, _ = placed
    before = uploads(vessels)
    daemon.pause("test")
    # The plan was adopted just before the pause took effect (an upload already queued).
    plan = daemon.status().plan
    daemon._dispatch(plan.model_copy(update={"plan_id": "queued"}), check_held=False)
    assert not wait_for(lambda: uploads(vessels) != before, timeout_s=0.5)
    daemon.resume("test")
    assert wait_for(lambda: all(n == before[v] + 1 for v, n in uploads(vessels).items()))


def test_hold_stops_every_vessel_pauses_and_resume_starts_the_missions_again(placed):
    daemon, vessels, _ = placed
    daemon.pause("test")  # else the loop may re-place the fleet without asv2 before the hold
    vessels["asv2"].link = LinkState.LOST
    reply = daemon.hold("test")
    assert reply.paused
    assert reply.vessels == {
        "asv1": "ok",
        "asv2": "not reachable (link lost)",
        "asv3": "ok",
    }
    assert (vessels["asv1"].mode, vessels["asv3"].mode) == ("HOLD", "HOLD")
    assert daemon.status().state == "paused"
    vessels["asv2"].link = LinkState.ONLINE
    before = uploads(vessels)
    daemon.resume("test")
    assert wait_for(lambda: all(v.starts == 2 for v in vessels.values()))
    assert all(v.mode == "AUTO" for v in vessels.values())
    assert uploads(vessels) == before  # they still held their missions: started, not sent again


def test_a_hold_during_an_upload_is_not_undone_by_the_mission_start_after_it(placed):
    daemon, vessels, _ = placed
    for vessel in vessels.values():
        vessel.upload_delay_s = 1.0
        vessel.upload_begun.clear()
    before = uploads(vessels)
    assert isinstance(daemon.request_replan(ReplanRequest(reason="new plan")), FormationPlan)
    assert wait_for(lambda: all(v.upload_begun.is_set() for v in vessels.values()))
    assert daemon.hold("test").vessels == dict.fromkeys(vessels, "ok")
    assert wait_for(lambda: all(n == before[v] + 1 for v, n in uploads(vessels).items()))
    assert not wait_for(lambda: any(v.mode != "HOLD" for v in vessels.values()), timeout_s=1.0)
    assert all(v.starts == 1 for v in vessels.values())  # the first plan's only
    daemon.resume("test")
    assert wait_for(lambda: all(v.starts == 2 and v.mode == "AUTO" for v in vessels.values()))
    assert all(n == before[v] + 1 for v, n in uploads(vessels).items())  # started, not resent


def test_a_dry_run_is_committed_as_it_was_shown(placed):
    daemon, vessels, log = placed
    first = daemon.status().plan
    dry = daemon.request_replan(ReplanRequest(reason="console", dry_run=True))
    publish(daemon, {**TARGETS, "auv3": (5.0, 60.0)}, time_s=1.0)  # the world moves on
    committed = daemon.request_replan(ReplanRequest(reason="console", commit=dry.plan_id))
    assert isinstance(committed, FormationPlan)
    assert committed.plan_id not in (dry.plan_id, first.plan_id)
    assert [(s.vessel, s.east, s.north) for s in committed.slots] == [
        (s.vessel, s.east, s.north) for s in dry.slots
    ]
    assert committed.reason == f"operator: console (dry run {dry.plan_id} committed)"
    assert daemon.status().plan.plan_id == committed.plan_id
    assert daemon.status().replans == 2
    assert log.last_plan().plan_id == committed.plan_id
    assert wait_for(lambda: all(len(v.uploads) == 2 for v in vessels.values()))
    again = daemon.request_replan(ReplanRequest(reason="console", commit=dry.plan_id))
    # a second commit (a double click): refused, saying what became of it
    assert again == ReplanError(
        error=f"{dry.plan_id} was committed already, as plan {committed.plan_id}"
    )


def test_a_dry_run_the_estimates_have_moved_on_from_is_not_committed(placed):
    # The console's run at --speed 10: a preview committed 90 s of wall after it was made
    # carried out a formation for where the AUVs had been 900 s of their travel before.
    daemon, _, _ = placed
    dry = daemon.request_replan(ReplanRequest(reason="console", dry_run=True))
    publish(daemon, time_s=dry.time + 121.0)
    answer = daemon.request_replan(ReplanRequest(reason="console", commit=dry.plan_id))
    assert answer == ReplanError(error="the dry run is 121 s old: preview again")


def test_a_dry_run_of_a_vessel_now_lost_is_not_committed(placed):
    daemon, vessels, _ = placed
    dry = daemon.request_replan(ReplanRequest(reason="console", dry_run=True))
    vessels["asv2"].link = LinkState.LOST
    answer = daemon.request_replan(ReplanRequest(reason="console", commit=dry.plan_id))
    assert isinstance(answer, ReplanError)
    assert answer.error == "asv2 no longer online: preview again"


def test_status_says_f_and_the_crlb_now_the_headings_the_datum_and_area(tmp_path):
    area = [[-150.0, -150.0], [150.0, -150.0], [150.0, 150.0], [-150.0, 150.0]]
    vessels = fleet()
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(make_config(planner={"starts": 4, "area": area}), vessels, log)
    publish(daemon)
    daemon.step()
    status = daemon.status()
    log.close()
    plan = status.plan
    # F now is F at the present positions, as the first plan's "before" says.
    assert status.objective_now == pytest.approx(plan.objective_before, rel=1e-9)
    assert all(t.crlb_rmse_now is not None and t.crlb_rmse_now > 0 for t in status.targets)
    assert [v.heading for v in status.vessels] == [45.0] * len(STARTS)
    assert status.datum == (47.0, 8.0)
    assert status.area == [tuple(point) for point in area]


@pytest.fixture
def planner_on_bus(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vessels = fleet()
    log = PlanLog(tmp_path / "plans.sqlite")
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as session:
        daemon = PlannerDaemon(make_config(), vessels, log)
        with PlannerNode(session, daemon, namespace="auvloc", status_period_s=0.2):
            daemon.start()
            publish(daemon)
            assert wait_for(lambda: all(v.starts == 1 for v in vessels.values()))
            yield endpoint, daemon, vessels
            daemon.stop(5.0)
    log.close()


def cli(*arguments):
    return CliRunner().invoke(app, list(arguments))


@pytest.mark.io
def test_pause_resume_and_hold_from_the_command_line(planner_on_bus):
    endpoint, daemon, vessels = planner_on_bus
    paused = cli("pause", "--connect", endpoint, "--reason", "survey boat passing")
    assert paused.exit_code == 0, paused.output
    assert "planner paused" in paused.stdout
    status = cli("status", "--json", "--connect", endpoint)
    assert json.loads(status.stdout)["state"] == "paused"
    view = cli("status", "--connect", endpoint).stdout
    assert "planner paused" in view
    assert f"F now {json.loads(status.stdout)['objective_now']:.4f}" in view
    vessels["asv3"].link = LinkState.LOST  # while paused: no re-placement races the hold
    held = cli("hold", "--connect", endpoint)
    assert held.exit_code == 1  # one vessel did not hold
    assert "asv1: HOLD" in held.stdout and "asv3: not reachable (link lost)" in held.stdout
    assert vessels["asv1"].mode == "HOLD"
    assert daemon.status().state == "paused"
    vessels["asv3"].link = LinkState.ONLINE
    resumed = cli("resume", "--json", "--connect", endpoint)
    assert resumed.exit_code == 0 and json.loads(resumed.stdout)["paused"] is False
    assert wait_for(lambda: vessels["asv1"].mode == "AUTO")  # its mission started again
    assert daemon.status().state == "planning"


@pytest.mark.io
def test_controls_without_a_daemon_fail_within_seconds():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])):
        result = cli("pause", "--connect", endpoint, "--timeout", "1")
    assert result.exit_code == 1
    assert "no planner daemon answered on auvloc/planner/pause" in result.output


def test_a_plan_whose_solve_a_pause_overtook_is_logged_and_not_carried_out(placed, monkeypatch):
    daemon, vessels, log = placed
    first = daemon.status().plan
    before = uploads(vessels)
    # the operator's pause lands while the loop solves
    undo = during_the_solve(monkeypatch, "replan", lambda: daemon.pause("operator"))
    vessels["asv3"].link = LinkState.LOST  # a fleet change: the loop re-places at once
    assert wait_for(lambda: len(log.plans()) == 2)
    overtaken = log.plans()[-1]
    assert overtaken.reason == "fleet changed: lost asv3 (paused meanwhile: not carried out)"
    assert log.last_plan().plan_id == first.plan_id  # a restart resumes the plan paused on
    status = daemon.status()
    assert status.state == "paused" and status.plan.plan_id == first.plan_id
    assert not wait_for(lambda: uploads(vessels) != before, timeout_s=0.5)

    undo()
    daemon.resume("test")
    assert wait_for(lambda: daemon.status().plan.reason == "fleet changed: lost asv3")
    assert wait_for(lambda: len(vessels["asv1"].uploads) == before["asv1"] + 1)
