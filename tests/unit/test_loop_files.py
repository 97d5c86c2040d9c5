"""The demo's files in its --work-dir: a second run there starts from a plan log of its own."""

from __future__ import annotations

import os
import socket

import pytest

from mission_planner.loop.processes import free_ports, write_loop_files
from protocol.scenario import load_scenario
from protocol.scenarios import scenario_dir


@pytest.mark.io  # the loop's free ports are found by binding sockets
def test_a_work_dir_used_again_keeps_the_earlier_plan_log_under_another_name(tmp_path):
    scenario = load_scenario(scenario_dir() / "paper-multi.toml")
    first = write_loop_files(scenario, tmp_path)
    first.plan_log.write_bytes(b"the first run's plans")
    first.plan_log.with_name("planner.sqlite-wal").write_bytes(b"its last transactions")

    second = write_loop_files(scenario, tmp_path)

    assert second.plan_log == first.plan_log and not second.plan_log.exists()
    kept = sorted(p.name for p in tmp_path.glob("planner-*"))
    assert len(kept) == 2 and kept[0].endswith("Z.sqlite") and kept[1] == f"{kept[0]}-wal"
    assert (tmp_path / kept[0]).read_bytes() == b"the first run's plans"
    assert (tmp_path / kept[1]).read_bytes() == b"its last transactions"


@pytest.mark.io
def test_two_earlier_plan_logs_of_one_second_are_both_kept(tmp_path):
    scenario = load_scenario(scenario_dir() / "paper-multi.toml")
    files = write_loop_files(scenario, tmp_path)
    for run in ("first", "second"):
        files.plan_log.write_bytes(f"the {run} run's plans".encode())
        os.utime(files.plan_log, (1_750_000_000, 1_750_000_000))  # both ended in one second
        write_loop_files(scenario, tmp_path)
    kept = {p.read_bytes() for p in tmp_path.glob("planner-*.sqlite")}
    assert kept == {b"the first run's plans", b"the second run's plans"}


@pytest.mark.io
@pytest.mark.parametrize("kind", [socket.SOCK_DGRAM, socket.SOCK_STREAM], ids=["udp", "tcp"])
def test_the_ports_of_one_run_are_all_different(kind):
    # One probe at a time, the system handed out one UDP port to two vessels of a SITL run
    # (the simulator then refused its scenario: duplicate mavlink).
    for _ in range(20):
        ports = free_ports(30, kind)
        assert len(set(ports)) == 30


@pytest.mark.io
def test_every_vessel_of_a_fleet_gets_its_own_endpoint(tmp_path):
    fleet = load_scenario(scenario_dir() / "fleet-10x10.toml")
    unlinked = [vessel.model_copy(update={"mavlink": None}) for vessel in fleet.vessels]
    files = write_loop_files(fleet.model_copy(update={"vessels": unlinked}), tmp_path)
    endpoints = [vessel.mavlink for vessel in load_scenario(files.scenario).vessels]
    assert len(set(endpoints)) == len(endpoints) == 10
