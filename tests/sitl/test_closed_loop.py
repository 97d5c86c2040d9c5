"""The closed loop, asserted: `mission-sim run` and `mission-planner serve` as processes on
loopback, joined by zenoh and MAVLink over UDP, as `mission-planner demo` runs them.

Each run is a few hundred simulated seconds at 20x (20-40 s of wall time).
"""

import contextlib
import socket
import sqlite3
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from mission_planner.loop import free_port, run_demo
from protocol.scenario import load_scenario
from protocol.scenarios import scenario_dir
from tests.support.hosts import LossyUdpProxy

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(300)]

PAPER_MULTI = scenario_dir() / "paper-multi.toml"


def scenario_copy(path: Path, *, ports: dict[str, int] | None = None, **tables) -> Path:
    """paper-multi with other vessel ports and some tables replaced."""
    document = tomllib.loads(PAPER_MULTI.read_text())
    for vessel in document["vessels"]:
        if ports is not None:
            vessel["mavlink"] = f"udpin:127.0.0.1:{ports[vessel['id']]}"
    for name, value in tables.items():
        document[name] = value
    path.write_text(tomli_w.dumps(document))
    return path


def uploads_in(work_dir: Path) -> list[tuple[str, str, str]]:
    with sqlite3.connect(work_dir / "planner.sqlite") as db:
        return db.execute(
            "SELECT plan_id, vessel, result FROM uploads ORDER BY upload_id"
        ).fetchall()


def test_demo_loop_places_the_fleet_and_the_estimates_get_better(tmp_path):
    ports = {vessel: free_port(socket.SOCK_DGRAM) for vessel in ("asv1", "asv2", "asv3")}
    scenario = scenario_copy(tmp_path / "scenario.toml", ports=ports)
    run = run_demo(load_scenario(scenario), tmp_path / "run", speed="20", duration_s=300.0)
    summary, recorder = run.summary, run.recorder
    assert summary.objective_after > summary.objective_before + 3.0
    assert summary.error_after < summary.error_before
    assert summary.settled
    for vessel, slot in summary.slots.items():
        assert np.hypot(*(np.array(summary.formation_after[vessel]) - slot)) <= 2.0 + 3.0
    plans = {plan.plan_id for plan in recorder.plans}
    uploads = uploads_in(tmp_path / "run")
    assert {plan_id for plan_id, _, _ in uploads} == plans
    assert all(result == "ok" for _, _, result in uploads)
    assert len(uploads) == summary.uploads == 3 * len(plans)


def test_moving_targets_are_followed_and_the_error_stays_bounded(tmp_path):
    document = tomllib.loads(PAPER_MULTI.read_text())
    for target in document["targets"]:
        target["ve"], target["vn"] = 0.08, 0.04
    document["ekf"] = {"process_noise": 1e-4}
    document["planner"].pop("area")
    for vessel in document["vessels"]:
        vessel.pop("mavlink")
    scenario = tmp_path / "moving.toml"
    scenario.write_text(tomli_w.dumps(document))
    worst = []  # (sim time, worst target's 10 s mean error)

    def watch(recorder):
        errors = recorder.mean_error(recorder.time_s - 10.0, recorder.time_s)
        if recorder.time_s > 120.0 and errors:
            worst.append((recorder.time_s, max(errors.values())))

    run = run_demo(
        load_scenario(scenario),
        tmp_path / "run",
        speed="20",
        duration_s=600.0,
        policy={"min_interval_s": 60.0, "replan_threshold": 0.05},
        on_progress=watch,
    )
    summary, recorder = run.summary, run.recorder
    assert len(recorder.plans) >= 3  # the first plan, and drift replans as the targets move on
    assert any(plan.reason.startswith("drift") for plan in recorder.plans)
    # Bounded: never more than twice the one-ping CRLB, and no worse late than early.
    assert max(error for _, error in worst) < 1.5
    early = [error for t, error in worst if t < 360.0]
    late = [error for t, error in worst if t >= 360.0]
    assert np.mean(late) < 2.0 * np.mean(early)
    assert summary.error_after < 1.0


def test_a_vessel_lost_mid_run_is_planned_around_and_used_again_when_back(tmp_path):
    ports = {vessel: free_port(socket.SOCK_DGRAM) for vessel in ("asv1", "asv2", "asv3")}
    scenario = scenario_copy(tmp_path / "scenario.toml", ports=ports)
    with LossyUdpProxy(ports["asv2"], drop=0.0, duplicate=0.0, seed=1) as proxy:
        events = {}

        def cut_and_restore(recorder):
            if recorder.time_s > 150.0 and "cut" not in events:
                events["cut"] = recorder.time_s
                proxy.drop = 1.0
            if recorder.time_s > 230.0 and "restored" not in events:
                events["restored"] = recorder.time_s
                proxy.drop = 0.0

        # Long enough for the two vessels to go to their two-vessel slots and come back.
        run = run_demo(
            load_scenario(scenario),
            tmp_path / "run",
            speed="20",
            duration_s=420.0,
            connections={"asv2": f"udpout:127.0.0.1:{proxy.port}"},
            on_progress=cut_and_restore,
        )
    summary, recorder = run.summary, run.recorder
    reasons = [plan.reason for plan in recorder.plans]
    lost = next(i for i, reason in enumerate(reasons) if "lost asv2" in reason)
    assert [slot.vessel for slot in recorder.plans[lost].slots] == ["asv1", "asv3"]
    back = next(i for i, reason in enumerate(reasons) if "back asv2" in reason)
    assert back > lost
    assert [slot.vessel for slot in recorder.plans[back].slots] == ["asv1", "asv2", "asv3"]
    uploads = uploads_in(tmp_path / "run")
    assert "asv2" in {
        vessel
        for plan_id, vessel, result in uploads
        if plan_id == recorder.plans[back].plan_id and result == "ok"
    }
    assert summary.settled


def test_the_loop_converges_over_lossy_mavlink_links(tmp_path):
    ports = {vessel: free_port(socket.SOCK_DGRAM) for vessel in ("asv1", "asv2", "asv3")}
    scenario = scenario_copy(tmp_path / "scenario.toml", ports=ports)
    with contextlib.ExitStack() as stack:
        proxies = {
            vessel: stack.enter_context(LossyUdpProxy(port, drop=0.25, duplicate=0.1, seed=index))
            for index, (vessel, port) in enumerate(ports.items())
        }
        # Slower: a transfer over this link takes seconds of wall time (retries on the spec's
        # 1.5 s timeouts), while the boats move in sim time.
        summary = run_demo(
            load_scenario(scenario),
            tmp_path / "run",
            speed="5",
            duration_s=300.0,
            connections={v: f"udpout:127.0.0.1:{p.port}" for v, p in proxies.items()},
        ).summary
    assert all(
        proxy.counts["up"][1] > 0 and proxy.counts["down"][1] > 0 for proxy in proxies.values()
    )
    assert summary.objective_after > summary.objective_before + 3.0
    assert summary.error_after < summary.error_before
    assert summary.settled
