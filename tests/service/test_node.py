"""The planner daemon on zenoh (loopback, multicast off) and the operator commands against it."""

import json
import re
import subprocess
import sys
import time

import pytest
import zenoh
from typer.testing import CliRunner

from mission_planner.cli import app
from mission_planner.service.bus import ask_status
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.node import PlannerNode
from mission_planner.service.planlog import PlanLog
from protocol import keys
from protocol.messages import FormationPlan, decode, encode
from protocol.zenoh_config import zenoh_config
from tests.support.net import free_port, wait_for

from .fakes import TARGETS, estimate_payload, fleet, guided_fleet, make_config

pytestmark = pytest.mark.io


@pytest.fixture
def planner_on_bus(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    vessels = fleet()
    log = PlanLog(tmp_path / "plans.sqlite")
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as session:
        nodes = []
        daemon = PlannerDaemon(
            make_config(), vessels, log, publish_plan=lambda plan: nodes[0].publish_plan(plan)
        )
        with PlannerNode(session, daemon, namespace="auvloc", status_period_s=0.2) as node:
            nodes.append(node)
            daemon.start()
            yield endpoint, daemon, vessels
            daemon.stop(5.0)
    log.close()


def cli(*arguments):
    return CliRunner().invoke(app, list(arguments))


def test_estimates_over_zenoh_give_a_published_plan_and_status(planner_on_bus):
    endpoint, _, vessels = planner_on_bus
    plans = []
    with zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session:
        session.declare_subscriber(
            keys.planner_plan("auvloc"), lambda s: plans.append(s.payload.to_bytes())
        )
        tokens = [
            str(r.ok.key_expr)
            for r in session.liveliness().get(keys.alive_all("auvloc"), timeout=2.0)
            if r.ok
        ]
        assert tokens == ["auvloc/alive/planner/planner"]
        time.sleep(0.3)
        for target, (east, north) in TARGETS.items():
            session.put(*estimate_payload(target, east, north))
        session.put("auvloc/targets/auv1/estimate", b"not json")
        assert wait_for(lambda: plans, timeout_s=15.0)
    plan = decode(FormationPlan, plans[0])
    assert plan.reason == "first plan"
    assert wait_for(lambda: all(v.uploads for v in vessels.values()))

    result = cli("status", "--json", "--connect", endpoint)
    assert result.exit_code == 0, result.stderr
    status = json.loads(result.stdout)
    assert {"vessels", "targets", "plan", "rejected"} <= set(status)
    assert status["plan"]["plan_id"] == plan.plan_id
    assert status["rejected"] == {"total": 1, "by_cause": {"not_json": 1}}
    assert [v["vessel"] for v in status["vessels"]] == ["asv1", "asv2", "asv3"]
    assert all(v["online"] == "online" and v["slot_east"] is not None for v in status["vessels"])

    table = cli("status", "--connect", endpoint)
    assert table.exit_code == 0
    for text in ("asv1", "auv3", plan.plan_id, "not_json 1"):
        assert text in table.stdout


def test_replan_over_zenoh_and_dry_run(planner_on_bus):
    endpoint, daemon, vessels = planner_on_bus
    for target, (east, north) in TARGETS.items():
        daemon.ingest_estimate(*estimate_payload(target, east, north))
    assert wait_for(lambda: daemon.status().plan is not None)
    first = daemon.status().plan.plan_id
    dry = cli("replan", "--json", "--dry-run", "--reason", "what if", "--connect", endpoint)
    assert dry.exit_code == 0, dry.stderr
    assert json.loads(dry.stdout)["reason"] == "operator: what if (dry run)"
    assert daemon.status().plan.plan_id == first
    real = cli("replan", "--connect", endpoint)
    assert real.exit_code == 0, real.stderr
    assert "operator: operator request" in real.stdout
    assert wait_for(lambda: all(len(v.uploads) == 2 for v in vessels.values()))


def test_replan_refused_by_the_daemon_names_the_reason(planner_on_bus):
    endpoint, _, _ = planner_on_bus
    result = cli("replan", "--connect", endpoint, "--timeout", "5")
    assert result.exit_code == 1
    assert "the planner did not replan: no estimate of auv1, auv2, auv3" in result.stderr


def test_status_without_a_daemon_fails_within_seconds():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])):
        result = cli("status", "--connect", endpoint, "--timeout", "1")
    assert result.exit_code == 1
    # zenoh ends the query at once, no queryable matching it: the line says so, not "within 1 s"
    assert "no planner daemon answered on auvloc/planner/status (none is on the bus)" in (
        result.stderr
    )


def test_status_with_an_identity_says_it_may_not_be_let_ask(tmp_path):
    # zenoh answers a query the router's access control denies as one nobody serves (L11):
    # with credentials, the line names both causes.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    (tmp_path / "users.txt").write_text("tracker:s3cret\n")
    (tmp_path / "router.json5").write_text(
        '{ transport: { auth: { usrpwd: { dictionary_file: "users.txt" } } } }'
    )
    identity = tmp_path / "tracker.json5"
    identity.write_text(
        '{ transport: { auth: { usrpwd: { user: "tracker", password: "s3cret" } } } }'
    )
    bus = zenoh_config(mode="peer", listen=[endpoint], config_file=tmp_path / "router.json5")
    with zenoh.open(bus):
        result = cli("status", "--connect", endpoint, "--zenoh-config", str(identity))
    assert result.exit_code == 1
    assert (
        "no planner daemon answered on auvloc/planner/status (none is on the bus, or your "
        "identity, user tracker, may not ask it)"
    ) in result.stderr


def test_status_with_nothing_listening_fails_at_once():
    result = cli("status", "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert result.exit_code == 1
    assert "cannot open a zenoh client session" in result.stderr


def test_watch_without_a_daemon_exits_1_saying_so_on_stderr():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])):
        result = cli("watch", "--connect", endpoint, "--duration", "1", "--interval", "0.3")
    assert result.exit_code == 1
    assert result.stderr.startswith(
        "no planner daemon answered on auvloc/planner/status (none is on the bus)"
    )
    assert result.stderr.endswith("\n")
    assert "no planner daemon" not in result.stdout


def test_watch_shows_the_live_status_and_stops_after_its_duration(planner_on_bus):
    endpoint, daemon, _ = planner_on_bus
    for target, (east, north) in TARGETS.items():
        daemon.ingest_estimate(*estimate_payload(target, east, north))
    assert wait_for(lambda: daemon.status().plan is not None)
    result = cli("watch", "--connect", endpoint, "--duration", "1.5", "--interval", "0.5")
    assert result.exit_code == 0, result.stderr
    for text in ("asv1", "asv3", "auv2", daemon.status().plan.plan_id):
        assert text in result.stdout


def test_watch_into_a_pipe_prints_each_status_as_it_comes(planner_on_bus):
    # rich's Live printed only its last frame, at exit: a log of `watch` held nothing until then.
    endpoint, _, _ = planner_on_bus
    command = [sys.executable, "-m", "mission_planner", "watch", "--connect", endpoint]
    watch = subprocess.Popen(
        [*command, "--duration", "60", "--interval", "0.5"], stdout=subprocess.PIPE, text=True
    )
    try:
        lines = []
        while not any(line.startswith("Vessels (planner") for line in lines):
            line = watch.stdout.readline()
            assert line, "watch ended before it printed a status"
            lines.append(line)
        assert watch.poll() is None  # printed while it runs on
        assert re.fullmatch(r"\d\d:\d\d:\d\d\n", lines[0])
    finally:
        watch.terminate()
        watch.communicate(timeout=20)


def test_a_rivals_status_heard_on_the_bus_stops_the_later_daemon(tmp_path):
    # what the start-up query can miss: a daemon that started first, heard only later
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = PlanLog(tmp_path / "plans.sqlite")
    rivals: list[str] = []
    with zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as session:
        daemon = PlannerDaemon(make_config(), fleet(), log)
        with PlannerNode(session, daemon, namespace="auvloc", on_rival=rivals.append):
            daemon.start()
            ours = daemon.status()
            earlier = ours.model_copy(
                update={"pid": 4242, "host": "topside", "started_at": ours.started_at - 60.0}
            )
            later = earlier.model_copy(update={"pid": 4343, "started_at": ours.started_at + 60.0})
            with zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as other:
                publisher = other.declare_publisher(keys.planner_status("auvloc"))
                for _ in range(20):  # until the peers have met
                    publisher.put(encode(later))
                    publisher.put(b"not a status")
                    time.sleep(0.1)
                assert rivals == []  # a later daemon and a stranger's payload: no rival
                assert wait_for(lambda: (publisher.put(encode(earlier)), rivals)[1], 10.0)
            daemon.stop(5.0)
    log.close()
    assert rivals == [
        "vessels asv1, asv2, asv3 are commanded by another planner daemon: process 4242 on "
        f"topside (plan log {tmp_path / 'plans.sqlite'}), which started first"
    ]


def test_a_horizon_replan_prints_its_paths_and_phi(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = PlanLog(tmp_path / "plans.sqlite")
    horizon = {"mode": "horizon", "horizon": {"horizon_s": 60.0, "step_s": 10.0, "period_s": 10.0}}
    daemon = PlannerDaemon(make_config(planner=horizon), guided_fleet(), log)
    with (
        zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as session,
        PlannerNode(session, daemon, namespace="auvloc", status_period_s=0.2),
    ):
        daemon.start()
        try:
            for target, (east, north) in TARGETS.items():
                daemon.ingest_estimate(*estimate_payload(target, east, north, ve=1.0, vn=0.5))
            assert wait_for(lambda: daemon.status().plan is not None)
            result = cli("replan", "--dry-run", "--connect", endpoint)
        finally:
            daemon.stop(5.0)
    log.close()
    assert result.exit_code == 0, result.stderr
    assert "Paths (E, N) m" in result.stdout
    assert ": Phi = " in result.stdout and ": F = " not in result.stdout


def test_a_flood_of_status_queries_is_answered_overloaded_not_queued_without_bound(planner_on_bus):
    endpoint, daemon, _ = planner_on_bus
    answer_status = daemon.status

    def slow_status():  # a daemon busy elsewhere: 10 ms a status
        time.sleep(0.01)
        return answer_status()

    daemon.status = slow_status
    with zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session:
        time.sleep(0.3)
        asks = [session.get(keys.planner_status("auvloc"), timeout=20.0) for _ in range(600)]
        replies = [reply for ask in asks for reply in ask]
    errors = [reply.err.payload.to_bytes() for reply in replies if reply.err is not None]
    assert len(replies) == 600  # every asker had its answer
    assert errors and all(b"the planner is overloaded: ask again" in error for error in errors)
    assert len(replies) - len(errors) >= 256
    assert daemon.rejected.counts().by_cause["overload"] == len(errors)


def test_status_through_the_daemons_own_endpoint_answers_after_a_router_it_knew_went_down(
    tmp_path,
):
    # zenoh replied "Timeout" for the dead route beside the daemon's answer, and the operator
    # read "the planner refused the status query: b'Timeout'".
    own, via_router = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    router = zenoh.open(zenoh_config(mode="router", listen=[via_router]))
    log = PlanLog(tmp_path / "plans.sqlite")
    try:
        with zenoh.open(zenoh_config(mode="peer", listen=[own], connect=[via_router])) as session:
            daemon = PlannerDaemon(make_config(), fleet(), log)
            with (
                PlannerNode(session, daemon, namespace="auvloc", status_period_s=0.2),
                zenoh.open(zenoh_config(mode="client", connect=[own])) as operator,
            ):
                assert wait_for(lambda: cli("status", "--connect", own).exit_code == 0)
                router.close()
                time.sleep(1.0)
                status = ask_status(operator, "auvloc", timeout_s=3.0)
    finally:
        log.close()
    assert status.state == "waiting"
