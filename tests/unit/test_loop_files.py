"""The demo's files in its --work-dir: a second run there starts from a plan log of its own."""

from __future__ import annotations

import pytest

from mission_planner.loop.processes import write_loop_files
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
