"""`mission-sim sweep` as its users run it: a LocalCluster of worker processes, the summary, the
plots, --resume, Ctrl-C, and bad input."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import tomli_w
from typer.testing import CliRunner

from protocol.scenario import read_toml
from protocol.scenarios import scenario_dir
from sim import sweep_engine
from sim.cli import app
from sim.sweep import METRICS, Cell, CellResult, Sweep, load_sweep
from sim.sweep_engine import SweepRun
from sim.sweep_store import METADATA_KEY, ResultStore
from tests.support.net import LOOPBACK, free_port, wait_for

MULTI = scenario_dir() / "paper-multi.toml"
AXES = {"noise.eta": [0.05, 0.08, 0.1, 0.15], "noise.gamma": [1.0, 1.2]}
STUDY = {"runs": 10, "duration": 20.0, "random_formations": 2, "seed": 3}
RUN_TIMEOUT_S = 240.0


def write_sweep(directory: Path, axes: dict[str, Any] = AXES) -> Path:
    """A sweep of the paper's example with a quick planner (2 starts, 1 hop): small cells."""
    base = read_toml(MULTI)
    base["planner"].update(starts=2, hops=1)
    (directory / "base.toml").write_text(tomli_w.dumps(base))
    path = directory / "sweep.toml"
    path.write_text(tomli_w.dumps({"base": "base.toml", "axes": axes, "study": STUDY}))
    return path


def mission_sim(*arguments: object) -> list[str]:
    return [sys.executable, "-m", "sim", *map(str, arguments)]


def numbers(path: Path) -> dict[str, dict[str, Any]]:
    """Each cell's numbers (what does not depend on where or when it ran), by cell."""
    return {
        row["cell"]: {name: row[name] for name in ("seed", "status", *METRICS)}
        for row in pq.read_table(path).to_pylist()
    }


@pytest.fixture(scope="module")
def full_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One whole sweep, as a user runs it: 8 cells on 2 worker processes, --json and --plot."""
    directory = tmp_path_factory.mktemp("sweep")
    sweep = write_sweep(directory)
    done = subprocess.run(
        mission_sim("sweep", sweep, "--workers", 2, "--json", "--plot", directory / "plots"),
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        check=False,
    )
    return {"sweep": sweep, "out": directory / "sweep.parquet", "done": done}


@pytest.mark.io
def test_a_sweep_writes_one_row_per_cell_and_prints_its_summary(full_run: dict[str, Any]) -> None:
    done = full_run["done"]
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no progress bar off a terminal, no worker's logging
    summary = json.loads(done.stdout)
    counts = [summary[key] for key in ("cells", "done", "failed", "missing")]
    assert counts == [8, 8, 0, 0]
    assert (summary["ran"], summary["done_before"], summary["interrupted"]) == (8, 0, False)
    assert summary["out"] == str(full_run["out"])
    assert summary["axes"] == AXES
    table = pq.read_table(full_run["out"]).to_pylist()
    assert sorted(row["cell"] for row in table) == sorted(
        f"noise.eta={eta},noise.gamma={gamma}" for eta in AXES["noise.eta"] for gamma in (1.0, 1.2)
    )
    assert len({row["worker"] for row in table}) == 2  # both workers took cells
    for row in table:
        assert row["status"] == "done" and row["error"] is None
        # The mean length of a 2-D error is sqrt(pi) / 2 = 0.886 of its RMS, so an efficient
        # filter's mean error, averaged from its start, is at least about that fraction of the
        # final CRLB (10 runs of 20 s: give it some sampling spread).
        assert 0.0 < row["planned_crlb_rmse"] < 1.25 * row["planned_mean_error"]
        assert row["planned_objective"] > row["random_objective"]
    eta_005 = [row for row in table if row["noise.eta"] == 0.05]
    entry = summary["by_axis"]["noise.eta"][0]
    assert (entry["value"], entry["cells"]) == (0.05, 2)
    assert entry["planned_mean_error"] == pytest.approx(
        sum(row["planned_mean_error"] for row in eta_005) / 2
    )


@pytest.mark.io
def test_plot_writes_a_figure_per_axis_and_a_heat_map_per_pair(full_run: dict[str, Any]) -> None:
    plots = full_run["out"].parent / "plots"
    names = sorted(path.name for path in plots.iterdir())
    assert names == ["noise.eta--noise.gamma.png", "noise.eta.png", "noise.gamma.png"]
    figures = json.loads(full_run["done"].stdout)["figures"]
    assert sorted(figures) == [str(plots / name) for name in names]
    for name in names:
        assert (plots / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (plots / name).stat().st_size > 30_000


@pytest.mark.io
def test_resume_of_a_complete_sweep_runs_nothing(full_run: dict[str, Any]) -> None:
    before = pq.read_table(full_run["out"])
    result = CliRunner().invoke(app, ["sweep", str(full_run["sweep"]), "--resume", "--json"])
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert (summary["done"], summary["ran"], summary["done_before"]) == (8, 0, 8)
    assert pq.read_table(full_run["out"]).equals(before)


@pytest.mark.io
def test_ctrl_c_keeps_what_is_done_and_resume_runs_the_rest(
    tmp_path: Path, full_run: dict[str, Any]
) -> None:
    """Ctrl-C reaches the sweep's whole process group, as from a terminal."""
    out = tmp_path / "interrupted.parquet"
    sweep = full_run["sweep"]
    process = subprocess.Popen(
        mission_sim("sweep", sweep, "--workers", 2, "--out", out),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert wait_for(out.exists, timeout_s=RUN_TIMEOUT_S, poll_s=0.05), "no cell finished"
        os.killpg(process.pid, signal.SIGINT)
        _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)
    assert process.returncode == 130, stderr
    assert "interrupted: keeping the cells done, stopping the others" in stderr
    assert "--resume runs the rest" in stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr
    kept = numbers(out)
    assert 1 <= len(kept) < 8
    assert {row["status"] for row in kept.values()} == {"done"}  # no cell failed of the Ctrl-C

    resumed = subprocess.run(
        mission_sim("sweep", sweep, "--out", out, "--resume", "--json", "--workers", 2),
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        check=False,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert (
        resumed.stderr == f"{out}: {len(kept)} of 8 cells done before; {8 - len(kept)} to run now\n"
    )
    assert json.loads(resumed.stdout)["ran"] == 8 - len(kept)
    assert pq.read_table(out).num_rows == 8
    assert numbers(out) == numbers(full_run["out"])  # same seed, same numbers, in any order


@pytest.mark.io
def test_sigterm_stops_the_sweep_as_ctrl_c_does_and_says_what_is_kept(
    tmp_path: Path, full_run: dict[str, Any]
) -> None:
    """What a batch system sends at its wall-time limit, to the sweep alone: it ended with exit
    143, no word and no --json."""
    out = tmp_path / "terminated.parquet"
    process = subprocess.Popen(
        mission_sim("sweep", full_run["sweep"], "--workers", 2, "--out", out, "--json"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for(out.exists, timeout_s=RUN_TIMEOUT_S, poll_s=0.05), "no cell finished"
        process.send_signal(signal.SIGTERM)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(10)
    assert process.returncode == 130, stderr
    assert "--resume runs the rest" in stderr and "Traceback" not in stderr
    summary = json.loads(stdout)
    assert summary["interrupted"] is True
    assert 1 <= summary["done"] == len(numbers(out)) < 8


def invoke(*arguments: object):
    return CliRunner().invoke(app, ["sweep", *map(str, arguments)])


def test_resume_says_the_rows_of_cells_not_in_the_grid(tmp_path: Path) -> None:
    """A value taken off an axis: its cells' rows stay in the file, said once, not summarised."""
    sweep_path = write_sweep(tmp_path)
    sweep = load_sweep(sweep_path)
    store = ResultStore(tmp_path / "sweep.parquet", sweep, resume=False)
    store.add(
        CellResult(cell.key, cell.seed, dict.fromkeys(METRICS, 1.0), None, 1.0, 0.5)
        for cell in sweep.cells
    )
    write_sweep(tmp_path, {**AXES, "noise.eta": [0.05]})
    result = invoke(sweep_path, "--resume", "--json")
    assert result.exit_code == 0, result.stderr
    out = tmp_path / "sweep.parquet"
    assert result.stderr.splitlines() == [  # each one line, not cut at 80 columns
        f"{out}: 2 of 2 cells done before; 0 to run now",
        f"{out}: 6 rows of cells not in this sweep's grid (the first: "
        "noise.eta=0.08,noise.gamma=1.0), kept in the file, left out of the summary",
    ]
    summary = json.loads(result.stdout)
    assert (summary["cells"], summary["done"], summary["ran"]) == (2, 2, 0)
    assert pq.read_table(tmp_path / "sweep.parquet").num_rows == 8


def test_resume_refuses_a_file_written_before_the_study_version_was_recorded(
    tmp_path: Path,
) -> None:
    """An older auvloc's file of the same sweep (its metadata without a study version): its
    integer axis values keyed as written (noise.gamma=1, now 1.0), its numbers of an older study.
    One line, exit 2, nothing run, the file as it was."""
    sweep_path = write_sweep(tmp_path, {"noise.gamma": [1, 2], "noise.eta": [0.02, 0.05]})
    sweep = load_sweep(sweep_path)
    out = tmp_path / "sweep.parquet"
    ResultStore(out, sweep, resume=False).add(
        CellResult(cell.key, cell.seed, dict.fromkeys(METRICS, 1.0), None, 1.0, 0.5)
        for cell in sweep.cells
    )
    table = pq.read_table(out)
    old_keys = [key.replace(".0,", ",") for key in table.column("cell").to_pylist()]
    assert old_keys[0] == "noise.gamma=1,noise.eta=0.02"
    table = table.set_column(0, table.schema.field(0), pa.array(old_keys))
    metadata = json.loads(table.schema.metadata[METADATA_KEY])
    metadata.pop("study_version", None)  # as an older auvloc wrote it
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: json.dumps(metadata)}), out)
    before = out.read_bytes()
    result = invoke(sweep_path, "--resume", "--json")
    assert result.exit_code == 2
    assert result.stderr == (
        f"{out}: its 4 rows were made by an earlier version of the study (study version 1; this "
        "auvloc's is 2, whose cell keys or numbers differ): give --out another file, or remove "
        "it to start again\n"
    )
    assert result.stdout == ""
    assert out.read_bytes() == before


@pytest.fixture
def cells_failing_at(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The cluster replaced by one that runs the cells not done, failing every one at the
    noise.eta values listed (the others done, with numbers from their seeds): the summary
    without a cluster or a study."""
    failing: list[float] = []

    def numbers(sweep: Sweep, cell: Cell) -> dict[str, float]:
        metrics = dict.fromkeys(METRICS, cell.seed % 100 + 1.0)
        if sweep.study.random_formations == 0:  # as run_cell gives them
            metrics.update({name: math.nan for name in METRICS if name.startswith("random_")})
            metrics.update(random_count=0, planned_beats=0)
        return metrics

    @contextlib.contextmanager
    def no_cluster(scheduler: str | None, workers: int | None) -> Iterator[None]:
        yield None

    def run_cells(client: None, sweep: Sweep, store: ResultStore, **_: Any) -> SweepRun:
        results = [
            CellResult(cell.key, cell.seed, {}, "planner failed", 1.0, 0.5)
            if dict(cell.values)["noise.eta"] in failing
            else CellResult(cell.key, cell.seed, numbers(sweep, cell), None, 1.0, 0.5)
            for cell in sweep.cells
            if cell.key not in store.done
        ]
        store.add(results)
        failed = sum(not result.ok for result in results)
        skipped = len(sweep.cells) - len(results)
        return SweepRun(len(sweep.cells), skipped, len(results), failed, 0, False, 1.0)

    monkeypatch.setattr(sweep_engine, "dask_client", no_cluster)
    monkeypatch.setattr(sweep_engine, "run_cells", run_cells)
    return failing


def test_a_value_with_no_cell_done_says_so_in_the_table_and_the_json(
    tmp_path: Path, cells_failing_at: list[float]
) -> None:
    cells_failing_at.append(0.05)
    sweep_path = write_sweep(tmp_path)
    table = invoke(sweep_path, "--out", tmp_path / "a.parquet")
    assert table.exit_code == 1, table.stderr
    (row,) = [line for line in table.stdout.splitlines() if "│ 0.05 " in line]
    assert [text.strip() for text in row.split("│")[3:7]] == ["0", "no cell done", "", ""]
    assert "nan" not in table.stdout
    result = invoke(sweep_path, "--out", tmp_path / "b.parquet", "--json")
    entry = json.loads(result.stdout)["by_axis"]["noise.eta"][0]
    assert entry == {
        "value": 0.05,
        "cells": 0,
        **dict.fromkeys(("planned_mean_error", "random_mean_error", "error_ratio")),
        "planned_mean_error_reason": "no cell done at this value",
        "random_mean_error_reason": "no cell done at this value",
        "error_ratio_reason": "no cell done at this value",
    }


def test_a_study_without_random_formations_says_so_in_the_table_and_the_json(
    tmp_path: Path, cells_failing_at: list[float]
) -> None:
    sweep_path = write_sweep(tmp_path)
    document = read_toml(sweep_path)
    document["study"]["random_formations"] = 0
    sweep_path.write_text(tomli_w.dumps(document))
    table = invoke(sweep_path, "--out", tmp_path / "a.parquet")
    assert table.exit_code == 0, table.stderr
    (row,) = [line for line in table.stdout.splitlines() if "│ 0.05 " in line]
    assert [text.strip() for text in row.split("│")[5:7]] == ["no random formations", ""]
    result = invoke(sweep_path, "--out", tmp_path / "b.parquet", "--json")
    entry = json.loads(result.stdout)["by_axis"]["noise.eta"][0]
    assert (entry["cells"], entry["random_mean_error"], entry["error_ratio"]) == (2, None, None)
    assert entry["planned_mean_error"] > 0.0
    reason = "no random formations (study.random_formations = 0)"
    assert entry["random_mean_error_reason"] == entry["error_ratio_reason"] == reason


def test_resume_says_at_its_start_what_is_done_and_what_runs_now(
    tmp_path: Path, cells_failing_at: list[float]
) -> None:
    sweep_path = write_sweep(tmp_path)
    sweep = load_sweep(sweep_path)
    out = tmp_path / "sweep.parquet"
    before = [  # 3 done, 1 failed (run again), 4 not run
        CellResult(cell.key, cell.seed, dict.fromkeys(METRICS, 1.0), None, 1.0, 0.5)
        for cell in sweep.cells[:3]
    ]
    before.append(CellResult(sweep.cells[3].key, sweep.cells[3].seed, {}, "boom", 1.0, 0.5))
    ResultStore(out, sweep, resume=False).add(before)
    result = invoke(sweep_path, "--resume", "--json")
    assert result.exit_code == 0, result.stderr
    assert result.stderr == f"{out}: 3 of 8 cells done before; 5 to run now\n"
    summary = json.loads(result.stdout)
    assert (summary["done_before"], summary["ran"], summary["done"]) == (3, 5, 8)


def test_a_sweep_with_no_cell_done_writes_no_empty_figures(
    tmp_path: Path, cells_failing_at: list[float]
) -> None:
    cells_failing_at.extend(AXES["noise.eta"])
    plots = tmp_path / "plots"
    result = invoke(write_sweep(tmp_path), "--plot", plots, "--json")
    assert result.exit_code == 1
    assert json.loads(result.stdout)["figures"] == []
    assert list(plots.iterdir()) == []
    assert result.stderr == "--plot: no cell done, so no figure written (each would be empty)\n"


def test_a_bad_cell_exits_2_naming_the_file_the_cell_and_the_key(tmp_path: Path) -> None:
    sweep = write_sweep(tmp_path, {"noise.eta": [0.05, -0.1], "noise.gamma": [1.0]})
    result = invoke(sweep)
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        f"{sweep}: cell (noise.eta=-0.1, noise.gamma=1.0): noise.eta: "
        "Input should be greater than or equal to 0"
    )
    assert result.stdout == ""
    assert not (tmp_path / "sweep.parquet").exists()  # nothing ran


def test_an_existing_results_file_needs_resume(tmp_path: Path) -> None:
    sweep = write_sweep(tmp_path)
    (tmp_path / "sweep.parquet").write_bytes(b"results of last week")
    result = invoke(sweep)
    assert result.exit_code == 2
    assert "sweep.parquet: exists; --resume to complete it" in result.stderr
    assert (tmp_path / "sweep.parquet").read_bytes() == b"results of last week"


def test_workers_are_for_the_local_cluster_only(tmp_path: Path) -> None:
    result = invoke(write_sweep(tmp_path), "--scheduler", "tcp://127.0.0.1:8786", "--workers", 2)
    assert result.exit_code == 2
    assert "--workers: an existing cluster (--scheduler) has its own workers" in result.stderr


@pytest.mark.io
def test_a_scheduler_that_does_not_answer_exits_1(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sweep_engine, "CONNECT_TIMEOUT_S", 1.0)
    address = f"tcp://{LOOPBACK}:{free_port()}"
    result = invoke(write_sweep(tmp_path), "--scheduler", address)
    assert result.exit_code == 1
    assert f"cannot reach the Dask scheduler at {address}" in result.stderr


def test_a_plot_directory_with_a_file_in_its_place_is_refused_before_any_cell_runs(
    tmp_path: Path,
) -> None:
    (tmp_path / "plots").write_text("not a directory")
    result = invoke(write_sweep(tmp_path), "--plot", tmp_path / "plots")
    assert result.exit_code == 2
    assert "exists and is not a directory" in " ".join(result.output.replace("│", " ").split())
    assert not (tmp_path / "sweep.parquet").exists()  # no cell ran
