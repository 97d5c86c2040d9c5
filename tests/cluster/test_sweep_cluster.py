"""A sweep on a real multi-process Dask cluster on loopback, one worker killed mid-run.

`dask scheduler` and two `dask worker` processes, started as the README says to start them on two
machines; `mission-sim sweep --scheduler`; one worker killed (SIGKILL, with its nanny) while it
runs a cell. Every cell must be in the Parquet exactly once, the killed worker's cell run again by
the other, and every number identical to a run of the same sweep on a LocalCluster.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
import tomli_w
from distributed import Client

from protocol.scenario import read_toml
from protocol.scenarios import scenario_dir
from sim.sweep import METRICS, load_sweep
from tests.support.net import LOOPBACK, free_port, wait_for

pytestmark = [pytest.mark.io, pytest.mark.timeout(300)]

MULTI = scenario_dir() / "paper-multi.toml"
AXES = {"noise.eta": [0.05, 0.08, 0.1, 0.15], "noise.gamma": [1.0, 1.1, 1.2]}
STUDY = {"runs": 20, "duration": 30.0, "random_formations": 3, "seed": 11}
START_TIMEOUT_S = 60.0
RUN_TIMEOUT_S = 240.0


def write_sweep(directory: Path) -> Path:
    """12 small cells: the paper's example with a quick planner (2 starts, 1 hop)."""
    base = read_toml(MULTI)
    base["planner"].update(starts=2, hops=1)
    (directory / "base.toml").write_text(tomli_w.dumps(base))
    path = directory / "sweep.toml"
    path.write_text(tomli_w.dumps({"base": "base.toml", "axes": AXES, "study": STUDY}))
    return path


def python_module(module: str, *arguments: object) -> list[str]:
    return [sys.executable, "-m", module, *map(str, arguments)]


def start(command: list[str], log: Path) -> subprocess.Popen[bytes]:
    """A process in its own session (its group is killed whole), logging to ``log``."""
    with log.open("wb") as handle:
        return subprocess.Popen(
            command, stdout=handle, stderr=subprocess.STDOUT, start_new_session=True
        )


def stop(process: subprocess.Popen[bytes]) -> None:
    """SIGTERM to the process's group, SIGKILL after 10 s."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(10)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        process.wait(10)


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """`dask scheduler` and workers "w1" and "w2" on loopback; always torn down."""
    port = free_port()
    address = f"tcp://{LOOPBACK}:{port}"
    scheduler = (
        "scheduler",
        "--host",
        LOOPBACK,
        "--port",
        port,
        "--dashboard-address",
        f"{LOOPBACK}:0",
    )
    processes = {"scheduler": start(python_module("dask", *scheduler), tmp_path / "scheduler.log")}
    try:
        for name in ("w1", "w2"):
            worker = ("worker", address, "--name", name, "--nthreads", 1, "--host", LOOPBACK)
            options = ("--no-dashboard", "--death-timeout", 30)
            processes[name] = start(
                python_module("dask", *worker, *options), tmp_path / f"{name}.log"
            )
        with Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
            workers = {w["name"]: a for a, w in client.scheduler_info()["workers"].items()}
            yield {"address": address, "client": client, "processes": processes, **workers}
    finally:
        for process in reversed(processes.values()):
            stop(process)


def numbers(path: Path) -> dict[str, dict[str, Any]]:
    """Each cell's numbers (what does not depend on where or when it ran), by cell."""
    rows = pq.read_table(path).to_pylist()
    assert len(rows) == len({row["cell"] for row in rows}), "a cell appears twice"
    return {row["cell"]: {name: row[name] for name in ("seed", "status", *METRICS)} for row in rows}


def test_a_worker_killed_mid_run_loses_nothing_and_changes_no_number(
    tmp_path: Path, cluster: dict[str, Any]
) -> None:
    sweep_path = write_sweep(tmp_path)
    grid = [cell.key for cell in load_sweep(sweep_path).cells]
    out = tmp_path / "cluster.parquet"
    client: Client = cluster["client"]
    options = ("--scheduler", cluster["address"], "--out", out, "--json")
    sweep = subprocess.Popen(
        python_module("sim", "sweep", sweep_path, *options),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        # Mid-run: some cells done, and w1 busy with one.
        assert wait_for(
            lambda: out.exists() and bool(client.processing()[cluster["w1"]]),
            timeout_s=RUN_TIMEOUT_S,
            poll_s=0.02,
        ), "w1 never ran a cell after the first had finished"
        running_on_w1 = [
            grid[int(key.rsplit("-", 1)[1])] for key in client.processing()[cluster["w1"]]
        ]
        os.killpg(cluster["processes"]["w1"].pid, signal.SIGKILL)
        stdout, stderr = sweep.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait(10)
    assert sweep.returncode == 0, stderr
    summary = json.loads(stdout)
    assert (summary["cells"], summary["done"], summary["failed"]) == (12, 12, 0)
    assert cluster["processes"]["w1"].wait(10) is not None

    rows = {row["cell"]: row for row in pq.read_table(out).to_pylist()}
    assert sorted(rows) == sorted(grid)  # every cell, and each once (numbers() checks)
    assert any(rows[key]["worker"] == cluster["w2"] for key in running_on_w1), (
        "the killed worker's cell was not run again elsewhere"
    )

    local = tmp_path / "local.parquet"
    done = subprocess.run(
        python_module("sim", "sweep", sweep_path, "--workers", 2, "--out", local),
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert numbers(out) == numbers(local)
