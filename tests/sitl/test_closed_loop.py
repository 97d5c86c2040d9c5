"""The closed loop, asserted: `mission-sim run` and `mission-planner serve` as processes on
loopback, joined by zenoh and MAVLink over UDP, as `mission-planner demo` runs them.

Each run is 300 to 900 simulated seconds at 20x (15-50 s of wall time).
"""

import contextlib
import socket
import sqlite3
import tomllib
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from mission_planner.loop import run_demo
from protocol.scenario import load_scenario
from protocol.scenarios import scenario_dir
from tests.support.hosts import LossyUdpProxy
from tests.support.net import free_port, free_ports

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(300)]

PAPER_MULTI = scenario_dir() / "paper-multi.toml"


def vessel_ports() -> dict[str, int]:
    """A UDP port for each vessel, three different ones (one at a time, the system handed out one
    port twice: 'vessels[2].mavlink: duplicate mavlink', in CI)."""
    return dict(zip(("asv1", "asv2", "asv3"), free_ports(3, socket.SOCK_DGRAM), strict=True))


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
    ports = vessel_ports()
    scenario = scenario_copy(tmp_path / "scenario.toml", ports=ports)
    console_port = free_port(socket.SOCK_STREAM)
    answered: list[int] = []
    run = run_demo(
        load_scenario(scenario),
        tmp_path / "run",
        speed="20",
        duration_s=300.0,
        console_port=console_port,
        # The URL given is one the page opens from at once, not "connection refused".
        on_console=lambda url: answered.append(urllib.request.urlopen(url, timeout=5).status),
    )
    summary, recorder = run.summary, run.recorder
    assert answered == [200]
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


def caught_up_at(recorder, within_m=10.0):
    """When every vessel was first within ``within_m`` of its slot in the plan of that moment."""
    plans = sorted(recorder.plans, key=lambda plan: plan.time)
    plan_times = np.array([plan.time for plan in plans])
    tracks = {v: np.array(recorder.tracks[v]) for v in recorder.vessel_ids}
    for t in tracks[recorder.vessel_ids[0]][:, 0]:
        index = int(np.searchsorted(plan_times, t, side="right")) - 1
        if index < 0:
            continue
        slots = {slot.vessel: (slot.east, slot.north) for slot in plans[index].slots}
        near = []
        for vessel, track in tracks.items():
            at = min(int(np.searchsorted(track[:, 0], t)), len(track) - 1)
            near.append(np.hypot(*(track[at, 1:] - slots[vessel])) <= within_m)
        if all(near):
            return float(t)
    return None


def test_auvs_at_1_5_m_s_are_tracked_with_a_bounded_error_through_the_run(tmp_path):
    """The top of the field's survey speeds, 60 % of the vessels' (tests/sitl/test_following.py
    has 1.0 m/s for 1200 s and the formation at its end; this, the error all along once the
    fleet has caught up with AUVs that set off before the daemon's first plan)."""
    document = tomllib.loads(PAPER_MULTI.read_text())
    for target in document["targets"]:
        target["ve"], target["vn"] = 1.2, 0.9
    document["ekf"] = {"process_noise": 0.01}
    document["planner"]["area"] = [[-2000, -2000], [2000, -2000], [2000, 2000], [-2000, 2000]]
    for vessel in document["vessels"]:
        vessel.pop("mavlink")
        vessel["max_speed"] = 2.5
    scenario = tmp_path / "moving.toml"
    scenario.write_text(tomli_w.dumps(document))
    worst = []  # (sim time, worst target's 10 s mean error)

    def watch(recorder):
        errors = recorder.mean_error(recorder.time_s - 10.0, recorder.time_s)
        if errors:
            worst.append((recorder.time_s, max(errors.values())))

    run = run_demo(
        load_scenario(scenario), tmp_path / "run", speed="20", duration_s=900.0, on_progress=watch
    )
    summary, recorder = run.summary, run.recorder
    caught_up = caught_up_at(recorder)
    assert caught_up is not None and caught_up < 600.0, (recorder.plans[0].time, caught_up)
    assert sum(plan.time > caught_up for plan in recorder.plans) >= 5  # replans all along
    # Bounded from then on: never twice the one-round CRLB (0.8 m), no worse late than early.
    after = [(t, error) for t, error in worst if t > caught_up + 10.0]
    peak_s, peak_m = max(after, key=lambda sample: sample[1])
    around = [(round(p.time), p.reason) for p in recorder.plans if abs(p.time - peak_s) < 120.0]
    assert peak_m < 1.5, (caught_up, peak_s, peak_m, around)
    middle = (caught_up + 900.0) / 2.0
    early = [error for t, error in after if t < middle]
    late = [error for t, error in after if t >= middle]
    assert np.mean(late) < 2.0 * np.mean(early)
    assert summary.error_after < 2.0 * summary.crlb_after


def test_a_vessel_lost_mid_run_is_planned_around_and_used_again_when_back(tmp_path):
    ports = vessel_ports()
    scenario = scenario_copy(tmp_path / "scenario.toml", ports=ports)
    with LossyUdpProxy(ports["asv2"], drop=0.0, duplicate=0.0, seed=1) as proxy:
        events = {}

        def cut_and_restore(recorder):
            # after the first plan, which a loaded machine makes late
            if recorder.time_s > 150.0 and recorder.plans and "cut" not in events:
                events["cut"] = recorder.time_s
                proxy.drop = 1.0
            if (
                "cut" in events
                and recorder.time_s > events["cut"] + 80.0
                and "restored" not in events
            ):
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
    ports = vessel_ports()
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
