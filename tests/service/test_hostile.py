"""The daemon against hostile input: every class of bad payload on its keys, then valid estimates
that it must plan on; bad plan logs; a second daemon on the same log or the same vessels."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import sqlite3
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest
import zenoh
from typer.testing import CliRunner

from mission_planner.cli import app
from mission_planner.service.bus import ask_status
from mission_planner.service.config import parse_config
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.mavlink_port import open_ports
from mission_planner.service.planlog import PlanLog, PlanLogError
from protocol import keys
from protocol.messages import FormationPlan, ReplanRequest, TargetEstimate, encode
from protocol.zenoh_config import zenoh_config
from tests.service.fakes import estimate_payload, fleet, make_config
from tests.service.serving import (
    TARGETS,
    free_endpoint,
    scripted_vessels,
    serving,
    write_config,
)
from tests.support.hosts import UdpVessel
from tests.support.net import wait_for

pytestmark = pytest.mark.timeout(120)


def estimate(target: str, **fields) -> bytes:
    east, north = TARGETS[target]
    values = {
        "target": target,
        "time": 1.0,
        "east": east,
        "north": north,
        "depth": 50.0,
        "covariance": ((0.25, 0.0), (0.0, 0.25)),
        **fields,
    }
    return encode(TargetEstimate(**values))


def hostile_payloads() -> dict[str, tuple[str, bytes]]:
    """cause -> (target, payload) for every kind of bad estimate we know of."""
    deep = b'{"schema": 1, "target": "auv1", "time": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    nan = json.loads(estimate("auv1").decode())
    return {
        "too_deep": ("auv1", deep[:60_000]),
        "oversize": ("auv1", b" " * 70_000),
        "not_json": ("auv1", b"\xff\xfe\x00garbage"),
        "schema": ("auv1", json.dumps({**nan, "schema": 2}).encode()),
        "non_finite": ("auv1", estimate("auv1").replace(b'"time":1.0', b'"time":NaN')),
        "invalid": ("auv1", json.dumps({**nan, "depth": -5.0}).encode()),
        "future": ("auv1", estimate("auv1", time=1e12)),
        "uncertain": ("auv2", estimate("auv2", time=2.0, covariance=((1e300, 0.0), (0.0, 1e300)))),
        "jump": ("auv3", estimate("auv3", time=5.0, east=10_000.0, north=10_000.0)),
        "key_mismatch": ("auv1", estimate("auv2")),
        "unknown_target": ("ghost", estimate("auv1").replace(b"auv1", b"ghost")),
    }


@pytest.mark.io
def test_no_payload_stops_the_daemon_from_planning_on_the_next_valid_estimates(tmp_path):
    vessels = scripted_vessels()
    endpoint = free_endpoint()
    with contextlib.ExitStack() as stack:
        hosts = {v: stack.enter_context(UdpVessel(vessel)) for v, vessel in vessels.items()}
        config = write_config(
            tmp_path / "planner.toml", {v: h.port for v, h in hosts.items()}, endpoint
        )
        with (
            serving(config, tmp_path / "serve.log") as process,
            zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session,
        ):

            def planned(count: int, targets=TARGETS, time_s: float = 1.0) -> bool:
                assert process.poll() is None, (tmp_path / "serve.log").read_text()
                for target, (east, north) in targets.items():
                    session.put(*estimate_payload(target, east, north, time_s=time_s))
                return all(v.uploads_accepted == count for v in vessels.values())

            assert wait_for(lambda: planned(1), timeout_s=60.0, poll_s=0.2)
            sent = hostile_payloads()

            def counted() -> bool:
                # Sent again until counted: zenoh may drop a put on a congested link.
                by_cause = ask_status(session, "auvloc").rejected.by_cause
                for cause, (target, payload) in sent.items():
                    if not by_cause.get(cause):
                        session.put(
                            f"auvloc/targets/{target}/estimate",
                            payload,
                            congestion_control=zenoh.CongestionControl.BLOCK,
                        )
                return all(by_cause.get(cause, 0) >= 1 for cause in sent)

            assert wait_for(counted, timeout_s=30.0, poll_s=0.2), ask_status(
                session, "auvloc"
            ).rejected
            deep = b'{"schema": 1, "reason": ' + b"[" * 20_000 + b"]" * 20_000 + b"}"
            replies = list(session.get(keys.planner_replan("auvloc"), payload=deep, timeout=10.0))
            assert replies and replies[0].err is not None
            # auv3 moves 60 m north in 40 s (1.5 m/s), as an AUV does: the fleet follows it.
            moved = {**TARGETS, "auv3": (5.0, 85.0)}
            assert wait_for(lambda: planned(2, moved, 41.0), timeout_s=60.0, poll_s=0.2)
            status = ask_status(session, "auvloc")

    assert status.rejected.by_cause["too_deep"] >= 2  # the estimate and the replan request
    assert all(thread.alive and thread.errors == 0 for thread in status.threads), status.threads
    assert {thread.name for thread in status.threads} >= {
        "planner-ingest",
        "planner-status",
        "planner-replan",
        "planner-loop",
        "vessel-asv1",
    }
    assert status.plan.reason.startswith("drift")
    target = {t.target: t for t in status.targets}["auv3"]
    assert (target.east, target.north) == (5.0, 85.0)


@pytest.mark.io
def test_a_second_daemon_on_the_same_plan_log_names_the_first_and_exits_1(tmp_path):
    vessels = scripted_vessels()
    with contextlib.ExitStack() as stack:
        hosts = {v: stack.enter_context(UdpVessel(vessel)) for v, vessel in vessels.items()}
        ports = {v: h.port for v, h in hosts.items()}
        config = write_config(tmp_path / "planner.toml", ports, free_endpoint())
        with serving(config, tmp_path / "serve.log") as first:
            assert wait_for(lambda: (tmp_path / "plans.sqlite.lock").exists(), timeout_s=20.0)
            second = CliRunner().invoke(app, ["serve", "--config", str(config)])

    assert second.exit_code == 1
    assert re.search(rf"plan log .*plans.sqlite is held by process {first.pid} on ", second.stderr)
    assert "one daemon per plan log" in second.stderr
    assert second.stderr.count("\n") == 1


@pytest.mark.io
def test_a_second_daemon_for_the_same_vessels_names_the_first_and_exits_1(tmp_path):
    vessels = scripted_vessels()
    endpoint = free_endpoint()
    with contextlib.ExitStack() as stack:
        hosts = {v: stack.enter_context(UdpVessel(vessel)) for v, vessel in vessels.items()}
        ports = {v: h.port for v, h in hosts.items()}
        (tmp_path / "first").mkdir()
        (tmp_path / "second").mkdir()
        first_config = write_config(tmp_path / "first" / "planner.toml", ports, endpoint)
        second_config = write_config(
            tmp_path / "second" / "planner.toml",
            ports,
            free_endpoint(),
            connect=[endpoint],
            plan_log="nodir/planner.sqlite",
        )
        with (
            serving(first_config, tmp_path / "first.log") as first,
            zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session,
        ):
            assert wait_for(lambda: _answers(session), timeout_s=20.0)
            second = subprocess.run(
                [sys.executable, "-m", "mission_planner", "serve", "--config", str(second_config)],
                capture_output=True,
                text=True,
                timeout=60,
            )

    assert second.returncode == 1, second.stderr
    assert (
        f"vessels asv1, asv2, asv3 are commanded by another planner daemon: process {first.pid}"
        in second.stderr
    )
    assert "Traceback" not in second.stderr
    # The plan log it made before it asked for rivals is gone again: its directory, the database
    # and the lock (the operator's report, L5).
    assert sorted(p.name for p in (tmp_path / "second").iterdir()) == ["planner.toml"]


@pytest.mark.io
def test_a_second_daemon_met_only_through_another_peer_stops_naming_the_first(tmp_path):
    # The deployed topology: every daemon connects to the simulator's peer, not to each other;
    # the start-up query may miss the first daemon (test_node: its statuses heard a moment later
    # do not), whichever catches it here
    vessels = scripted_vessels()
    hub = free_endpoint()
    with contextlib.ExitStack() as stack:
        stack.enter_context(zenoh.open(zenoh_config(mode="peer", listen=[hub])))
        hosts = {v: stack.enter_context(UdpVessel(vessel)) for v, vessel in vessels.items()}
        ports = {v: h.port for v, h in hosts.items()}
        (tmp_path / "first").mkdir()
        (tmp_path / "second").mkdir()
        first_config = write_config(
            tmp_path / "first" / "planner.toml", ports, free_endpoint(), connect=[hub]
        )
        second_config = write_config(
            tmp_path / "second" / "planner.toml", ports, free_endpoint(), connect=[hub]
        )
        with serving(first_config, tmp_path / "first.log") as first:
            assert wait_for(
                lambda: "planner up" in (tmp_path / "first.log").read_text(), timeout_s=30.0
            )
            second = subprocess.run(
                [sys.executable, "-m", "mission_planner", "serve", "--config", str(second_config)],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert first.poll() is None  # the first goes on

    assert second.returncode == 1, second.stderr
    assert (
        f"vessels asv1, asv2, asv3 are commanded by another planner daemon: process {first.pid}"
        in second.stderr
    )
    assert "Traceback" not in second.stderr


@pytest.mark.io
def test_a_later_daemon_that_hears_its_rival_only_by_its_statuses_commands_nothing(tmp_path):
    # The rival has no queryable here (the start-up query finds nothing, as when discovery had not
    # reached it yet); its status comes once a second, as a daemon's does, and the estimates are
    # there from the start: without the watch before the first plan, this daemon uploaded to the
    # rival's fleet and stopped only a second later.
    vessels = scripted_vessels()
    hub = free_endpoint()
    log = PlanLog(tmp_path / "rival.sqlite")
    own = PlannerDaemon(make_config(), fleet(), log).status()
    log.close()
    rival = own.model_copy(update={"pid": 4242, "host": "topside", "started_at": 1.0})
    stop = threading.Event()
    with contextlib.ExitStack() as stack:
        hub_session = stack.enter_context(zenoh.open(zenoh_config(mode="peer", listen=[hub])))
        hosts = {v: stack.enter_context(UdpVessel(vessel)) for v, vessel in vessels.items()}
        config = write_config(
            tmp_path / "planner.toml", {v: h.port for v, h in hosts.items()}, free_endpoint(),
            connect=[hub],
        )  # fmt: skip

        def bus() -> None:
            next_status = 0.0
            while not stop.wait(0.1):
                for target, (east, north) in TARGETS.items():
                    hub_session.put(*estimate_payload(target, east, north))
                if time.monotonic() >= next_status:
                    hub_session.put(keys.planner_status("auvloc"), encode(rival))
                    next_status = time.monotonic() + 1.0

        publisher = threading.Thread(target=bus)
        publisher.start()
        stack.callback(publisher.join)
        stack.callback(stop.set)
        second = subprocess.run(
            [sys.executable, "-m", "mission_planner", "serve", "--config", str(config)],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=tmp_path,
        )

    assert second.returncode == 1, second.stderr
    assert "commanded by another planner daemon: process 4242 on topside" in second.stderr
    assert [vessel.uploads_accepted for vessel in vessels.values()] == [0, 0, 0]
    assert "first plan" not in second.stderr
    # It stopped for its rival, and says so last; no thread of it died.
    assert "died" not in second.stderr and "CRITICAL" not in second.stderr
    assert second.stderr.rstrip().endswith("which started first; this one stopped")
    # Of its own plan log (plans.sqlite) nothing is left: it stopped before it started.
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "planner.toml",
        "rival.sqlite",
        "rival.sqlite.lock",
    ]


def _answers(session: zenoh.Session) -> bool:
    try:
        ask_status(session, "auvloc", timeout_s=1.0)
    except RuntimeError:
        return False
    return True


@pytest.mark.parametrize(
    ("content", "code", "message"),
    [
        (b"SQLite format 3\x00" + b"\xde\xad" * 2000, 2, "is not a usable SQLite plan log"),
        (b"this is no database at all, just text\n" * 100, 2, "is not a usable SQLite plan log"),
    ],
    ids=["corrupt-sqlite", "not-sqlite"],
)
def test_a_plan_log_that_is_not_one_is_refused(tmp_path, content, code, message):
    path = tmp_path / "plans.sqlite"
    path.write_bytes(content)
    with pytest.raises(PlanLogError, match=message) as raised:
        PlanLog(path)
    assert raised.value.code == code
    open_files = [os.readlink(fd) for fd in Path("/proc/self/fd").iterdir() if fd.is_symlink()]
    assert str(path) not in open_files  # refused, and let go of
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plans.sqlite"]  # no lock file left


def test_a_discarded_plan_log_leaves_nothing_that_opening_it_made(tmp_path):
    PlanLog(tmp_path / "nodir" / "deeper" / "planner.sqlite").discard()
    assert list(tmp_path.iterdir()) == []
    # A log that was there keeps its plans, and its lock file that was there too.
    PlanLog(tmp_path / "plans.sqlite").close()
    PlanLog(tmp_path / "plans.sqlite").discard()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plans.sqlite", "plans.sqlite.lock"]


def test_a_plan_log_written_to_before_it_is_discarded_is_kept(tmp_path):
    # An operator's replan answered in the seconds a daemon listens for rivals, before it stops.
    log = PlanLog(tmp_path / "nodir" / "planner.sqlite")
    plan = FormationPlan(
        plan_id="dry1", time=0.0, objective=1.0, method="global", slots=[], targets=[]
    )
    log.record_plan(plan, {}, executed=False)
    log.discard()
    assert [p.plan_id for p in PlanLog(tmp_path / "nodir" / "planner.sqlite").plans()] == ["dry1"]


def test_a_clock_stepped_back_does_not_make_a_restart_resume_an_older_plan(tmp_path, monkeypatch):
    # A boat's computer that sets its clock from GPS after boot: the second plan is stamped
    # earlier than the first.
    log = PlanLog(tmp_path / "plans.sqlite")
    plans = []
    for plan_id, stamp in (("older", 1_800_000_000.0), ("newer", 1_700_000_000.0)):
        monkeypatch.setattr(time, "time", lambda stamp=stamp: stamp)
        plan = FormationPlan(
            plan_id=plan_id, time=0.0, objective=1.0, method="global", slots=[], targets=[]
        )
        log.record_plan(plan, {}, executed=True)
        plans.append(plan_id)
    monkeypatch.undo()
    try:
        assert log.last_plan().plan_id == "newer"
        assert [plan.plan_id for plan in log.plans()] == plans
    finally:
        log.close()


def test_an_empty_plan_log_file_becomes_a_plan_log(tmp_path):
    path = tmp_path / "plans.sqlite"
    path.write_bytes(b"")
    log = PlanLog(path)
    try:
        assert log.last_plan() is None
    finally:
        log.close()
    with sqlite3.connect(path) as db:
        assert {row[0] for row in db.execute("SELECT name FROM sqlite_master")} >= {"plans"}


def test_dry_runs_do_not_grow_the_plan_log_without_bound(tmp_path):
    log = PlanLog(tmp_path / "plans.sqlite")
    config = make_config(log={"dry_runs_kept": 5}, limits={"operator_requests_per_minute": 600})
    daemon = PlannerDaemon(config, fleet(), log)
    daemon.start()
    try:
        for target, (east, north) in TARGETS.items():
            daemon.ingest_estimate(*estimate_payload(target, east, north))
        answers = [daemon.request_replan(ReplanRequest(dry_run=True)) for _ in range(12)]
    finally:
        daemon.stop()
        log.close()
    assert all(answer.reason.endswith("(dry run)") for answer in answers)
    with sqlite3.connect(tmp_path / "plans.sqlite") as db:
        assert db.execute("SELECT COUNT(*) FROM plans WHERE executed = 0").fetchone()[0] == 5


def test_operator_requests_over_the_rate_limit_are_answered_and_counted(tmp_path):
    now = [0.0]
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(make_config(), fleet(), log, clock=lambda: now[0])
    answers = [daemon.request_replan(ReplanRequest(dry_run=True), timeout_s=0.01) for _ in range(8)]
    now[0] = 10.0  # one token back (6 a minute)
    later = daemon.request_replan(ReplanRequest(dry_run=True), timeout_s=0.01)
    log.close()

    refused = [a.error for a in answers if a.error.startswith("rate limited")]
    assert len(refused) == 2
    assert refused[0] == (
        "rate limited: 6 operator requests at once, then one every 10 s; the next in 10 s"
    )
    assert not later.error.startswith("rate limited")
    assert daemon.status().rejected.by_cause == {"rate_limited": 2}


def test_a_rate_limited_operator_is_told_a_wait_that_is_never_0_s(tmp_path):
    now = [0.0]
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(make_config(), fleet(), log, clock=lambda: now[0])
    for _ in range(6):
        daemon.request_replan(ReplanRequest(dry_run=True), timeout_s=0.01)
    now[0] = 9.7  # 0.3 s before the next token (6 a minute)
    refused = daemon.request_replan(ReplanRequest(dry_run=True), timeout_s=0.01)
    log.close()
    assert refused.error.endswith("the next in 1 s")


class _Fatal(BaseException):
    """What no guard catches (as a MemoryError or a bug in a guard itself would escape)."""


@pytest.mark.io
def test_a_thread_that_dies_stops_the_daemon_with_exit_1(tmp_path, monkeypatch):
    def die(self, key, payload):
        raise _Fatal("the ingest thread is gone")

    monkeypatch.setattr(PlannerDaemon, "ingest_estimate", die)
    vessels = scripted_vessels()
    endpoint = free_endpoint()
    with contextlib.ExitStack() as stack:
        hosts = {v: stack.enter_context(UdpVessel(vessel)) for v, vessel in vessels.items()}
        config = write_config(
            tmp_path / "planner.toml", {v: h.port for v, h in hosts.items()}, endpoint
        )
        with zenoh.open(zenoh_config(mode="peer", connect=[endpoint])) as session:
            stopped = []

            def publish() -> None:
                # The daemon opens its session after this one: keep publishing until it is gone.
                while not stopped:
                    session.put(*estimate_payload("auv1", -20.0, -20.0))
                    time.sleep(0.1)

            publisher = threading.Thread(target=publish, daemon=True)
            publisher.start()
            result = CliRunner().invoke(app, ["serve", "--config", str(config)])
            stopped.append(True)
            publisher.join(5.0)

    assert result.exit_code == 1, result.output
    assert (
        "mission-planner serve: thread planner-ingest died: _Fatal: the ingest thread is gone"
        in result.stderr
    )


@pytest.mark.io
def test_a_vessel_that_signs_with_another_key_is_named_in_the_log_and_in_status(tmp_path, caplog):
    # The boat was given a new key, or the wrong file was copied: it is never heard, so no
    # operation on it ever fails to say why; it showed "waiting for link" and nothing else.
    (tmp_path / "asv1.key").write_bytes(bytes(range(32)))
    vessels = scripted_vessels()
    with (
        UdpVessel(vessels["asv1"], signing_key=bytes(32)) as signing,
        UdpVessel(vessels["asv2"]) as second,
        UdpVessel(vessels["asv3"]) as third,
        zenoh.open(zenoh_config(mode="peer", listen=[free_endpoint()])) as session,
    ):
        path = write_config(
            tmp_path / "planner.toml",
            {"asv1": signing.port, "asv2": second.port, "asv3": third.port},
            free_endpoint(),
        )
        data = tomllib.loads(path.read_text())
        data["vessels"][0]["signing_key"] = "asv1.key"
        config = parse_config(data, source=str(path), base=tmp_path)
        ports, transports = open_ports(config, session)
        log = PlanLog(tmp_path / "plans.sqlite")
        daemon = PlannerDaemon(config, ports, log)
        try:
            with caplog.at_level(logging.WARNING, logger="auvloc.planner"):
                assert wait_for(
                    lambda: (daemon.step(), vessel_of(daemon, "asv1").last_error)[1] is not None,
                    timeout_s=15.0,
                )
                for _ in range(20):
                    daemon.step()
            status = vessel_of(daemon, "asv1")
        finally:
            for port in ports.values():
                port.close()
            for transport in transports.values():
                transport.close()
            log.close()
    assert status.online != "online" and status.rejected_frames > 0
    assert "system 1 signs with another key" in status.last_error
    warned = [r.getMessage() for r in caplog.records if "signs with another key" in r.getMessage()]
    assert len(warned) == 1 and warned[0].startswith("asv1: system 1 signs with another key")


def vessel_of(daemon: PlannerDaemon, vessel_id: str):
    return next(v for v in daemon.status().vessels if v.vessel == vessel_id)
