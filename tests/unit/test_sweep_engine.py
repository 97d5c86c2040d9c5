"""Running cells on a Dask cluster: every cell once, failures recorded, resume, the progress bar.

The cells' work is replaced by small functions (the study itself is tested in test_sweep.py):
what is under test is the engine around it.
"""

from __future__ import annotations

import io
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import dask
import pytest
import tomli_w
from distributed import Client, LocalCluster
from rich.console import Console

from protocol.scenarios import scenario_dir
from sim.sweep import METRICS, Cell, CellResult, StudyTable, Sweep, load_sweep
from sim.sweep_engine import run_cells, says_no_workers
from sim.sweep_store import ResultStore, read_results

pytestmark = pytest.mark.io  # a LocalCluster of worker processes

MULTI = scenario_dir() / "paper-multi.toml"
FAILING = "noise.eta=0.3"


def echo(cell: Cell, study: StudyTable) -> CellResult:
    """A cell of no work whose numbers come from its seed, failing (raising) for one key."""
    if cell.key == FAILING:
        raise RuntimeError("this cell cannot be run")
    metrics = dict.fromkeys(METRICS, float(cell.seed % 1000))
    return CellResult(cell.key, cell.seed, metrics, None, 0.0, 0.0)


def die_on_failing(cell: Cell, study: StudyTable) -> CellResult:
    """Kills the worker process on the failing key, as a segfault or the OOM killer would."""
    if cell.key == FAILING:
        os._exit(1)
    return echo(cell, study)


@pytest.fixture
def sweep(tmp_path: Path) -> Sweep:
    path = tmp_path / "sweep.toml"
    axes = {"noise.eta": [0.05, 0.1, 0.2, 0.3, 0.4, 0.5]}
    path.write_text(tomli_w.dumps({"base": str(MULTI), "axes": axes}))
    return load_sweep(path)


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    """Two single-thread workers in this process: quick to start, real Dask scheduling."""
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0"
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def rows(path: Path) -> list[dict]:
    return read_results(path)[0].to_pylist()


def test_every_cell_once_and_a_raising_cell_recorded_with_its_error(
    tmp_path: Path, sweep: Sweep, client: Client
) -> None:
    out = tmp_path / "results.parquet"
    run = run_cells(client, sweep, ResultStore(out, sweep, resume=False), work=echo)
    assert (run.total, run.skipped, run.ran, run.failed, run.interrupted) == (6, 0, 6, 1, False)
    table = rows(out)
    assert [row["cell"] for row in table] == [cell.key for cell in sweep.cells]
    by_key = {row["cell"]: row for row in table}
    assert by_key[FAILING]["status"] == "failed"
    assert by_key[FAILING]["error"] == "RuntimeError: this cell cannot be run"
    for cell in sweep.cells:
        if cell.key != FAILING:
            assert by_key[cell.key]["planned_mean_error"] == float(cell.seed % 1000)
            assert by_key[cell.key]["worker"].startswith("inproc://")


def test_resume_runs_only_what_is_not_done(tmp_path: Path, sweep: Sweep, client: Client) -> None:
    out = tmp_path / "results.parquet"
    done_before = dict.fromkeys(METRICS, -1.0)
    ResultStore(out, sweep, resume=False).add(
        [
            CellResult(sweep.cells[0].key, 0, done_before, None, 0.0, 0.0),
            CellResult(sweep.cells[1].key, 0, {}, "failed last time", 0.0, 0.0),
        ]
    )
    run = run_cells(client, sweep, ResultStore(out, sweep, resume=True), work=echo)
    assert (run.skipped, run.ran) == (1, 5)
    by_key = {row["cell"]: row for row in rows(out)}
    assert len(by_key) == 6
    assert by_key[sweep.cells[0].key]["planned_mean_error"] == -1.0  # not run again
    assert by_key[sweep.cells[1].key]["status"] == "done"  # run again


def test_a_cell_that_kills_its_worker_every_time_is_recorded_and_the_rest_go_on(
    tmp_path: Path, sweep: Sweep
) -> None:
    out = tmp_path / "results.parquet"
    with (
        # One cell on the worker at a time, so that only the killer is there when it dies.
        dask.config.set(
            {
                "distributed.scheduler.allowed-failures": 1,
                "distributed.scheduler.worker-saturation": 1.0,
            }
        ),
        LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, dashboard_address="127.0.0.1:0"
        ) as cluster,
        Client(cluster) as client,
    ):
        run = run_cells(client, sweep, ResultStore(out, sweep, resume=False), work=die_on_failing)
    assert (run.ran, run.failed) == (6, 1)
    by_key = {row["cell"]: row for row in rows(out)}
    assert by_key[FAILING]["error"].startswith("its worker died every time it ran it")
    assert sum(row["status"] == "done" for row in by_key.values()) == 5


def test_the_progress_bar_is_drawn_on_the_console_given_only(
    tmp_path: Path, sweep: Sweep, client: Client, capsys: pytest.CaptureFixture[str]
) -> None:
    screen = io.StringIO()
    console = Console(file=screen, force_terminal=True, width=120)
    run_cells(
        client,
        sweep,
        ResultStore(tmp_path / "a.parquet", sweep, resume=False),
        work=echo,
        console=console,
    )
    assert "cells," in screen.getvalue()
    assert "1 failed" in screen.getvalue()
    capsys.readouterr()
    run_cells(client, sweep, ResultStore(tmp_path / "b.parquet", sweep, resume=False), work=echo)
    assert capsys.readouterr() == ("", "")


def test_a_cluster_without_workers_is_said_and_the_sweep_waits_for_one(
    tmp_path: Path, sweep: Sweep
) -> None:
    """The line comes while nothing runs; a worker that comes then runs every cell."""
    screen = io.StringIO()
    console = Console(file=screen, force_terminal=False, width=200)
    seen = threading.Event()

    def add_a_worker_once_said(cluster: LocalCluster) -> None:
        deadline = time.monotonic() + 60.0  # bounded: a worker comes in any case
        while "has no workers" not in screen.getvalue() and time.monotonic() < deadline:
            time.sleep(0.05)
        seen.set()
        cluster.scale(1)

    with (
        LocalCluster(
            n_workers=0, threads_per_worker=1, processes=False, dashboard_address="127.0.0.1:0"
        ) as cluster,
        Client(cluster) as empty,
    ):
        helper = threading.Thread(target=add_a_worker_once_said, args=(cluster,))
        helper.start()
        store = ResultStore(tmp_path / "out.parquet", sweep, resume=False)
        run = run_cells(empty, sweep, store, work=echo, console=console)
        helper.join()
    lines = [line for line in screen.getvalue().splitlines() if "no workers" in line]
    assert lines == [f"the cluster at {cluster.scheduler_address} has no workers; waiting for one"]
    assert seen.is_set()
    assert (run.ran, run.failed) == (6, 1)


def test_no_workers_is_said_at_the_start_and_when_the_last_one_leaves_only() -> None:
    assert says_no_workers(None, 0)
    assert says_no_workers(2, 0)
    assert not says_no_workers(0, 0)  # said already
    assert not says_no_workers(None, 2)
    assert not says_no_workers(0, 1)
    assert not says_no_workers(3, 1)
