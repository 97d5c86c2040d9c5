"""The sweep's Parquet table: one row per cell, atomic rewrites, and resuming only the same sweep."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import tomli_w

from protocol.scenarios import scenario_dir
from sim import sweep_store
from sim.sweep import METRICS, STUDY_VERSION, CellResult, Sweep, load_sweep
from sim.sweep_store import METADATA_KEY, ResultStore, SweepFileError, read_results

MULTI = scenario_dir() / "paper-multi.toml"


def make_sweep(tmp_path: Path, **study: object) -> Sweep:
    path = tmp_path / "sweep.toml"
    axes = {"noise.eta": [0.05, 0.1], "vessels.count": [3, 4], "planner.method": ["global"]}
    document = {"base": str(MULTI), "axes": axes, "study": {"runs": 10, "duration": 20.0, **study}}
    path.write_text(tomli_w.dumps(document))
    return load_sweep(path)


def result(sweep: Sweep, index: int, *, error: str | None = None, value: float = 1.0) -> CellResult:
    cell = sweep.cells[index]
    metrics = {} if error else dict.fromkeys(METRICS, value)
    return CellResult(cell.key, cell.seed, metrics, error, 2.0, 0.5, "tcp://127.0.0.1:1")


def test_rows_are_written_as_they_come_one_per_cell_in_the_grids_order(tmp_path: Path) -> None:
    sweep = make_sweep(tmp_path)
    out = tmp_path / "results.parquet"
    store = ResultStore(out, sweep, resume=False)
    store.add([result(sweep, 2), result(sweep, 0, error="planner failed")])
    table, metadata = read_results(out)
    assert table.column("cell").to_pylist() == [sweep.cells[0].key, sweep.cells[2].key]
    assert table.column("status").to_pylist() == ["failed", "done"]
    assert table.column("error").to_pylist() == ["planner failed", None]
    assert table.column("planned_mean_error").to_pylist() == [None, 1.0]
    assert table.column("noise.eta").to_pylist() == [0.05, 0.1]
    assert table.column("vessels.count").to_pylist() == [3, 3]
    assert table.schema.field("vessels.count").type == pa.int64()
    assert table.schema.field("planner.method").type == pa.string()
    assert table.schema.field("planned_beats").type == pa.int64()
    assert metadata["fingerprint"] == sweep.fingerprint
    assert metadata["axes"]["noise.eta"] == [0.05, 0.1]

    store.add([result(sweep, 0, value=3.0)])  # the failed cell ran again: its row is replaced
    table, _ = read_results(out)
    assert table.num_rows == 2
    assert table.column("planned_mean_error").to_pylist() == [3.0, 1.0]
    assert store.done == {sweep.cells[0].key, sweep.cells[2].key}


def test_an_existing_file_is_never_overwritten_without_resume(tmp_path: Path) -> None:
    sweep = make_sweep(tmp_path)
    out = tmp_path / "results.parquet"
    ResultStore(out, sweep, resume=False).add([result(sweep, 0)])
    with pytest.raises(SweepFileError, match=r"results\.parquet: exists; --resume to complete it"):
        ResultStore(out, sweep, resume=False)
    assert read_results(out)[0].num_rows == 1


def test_resume_keeps_what_was_done_and_runs_failed_cells_again(tmp_path: Path) -> None:
    sweep = make_sweep(tmp_path)
    out = tmp_path / "results.parquet"
    ResultStore(out, sweep, resume=False).add(
        [result(sweep, 0), result(sweep, 1, error="boom"), result(sweep, 3)]
    )
    resumed = ResultStore(out, sweep, resume=True)
    assert resumed.done == {sweep.cells[0].key, sweep.cells[3].key}
    resumed.add([result(sweep, 1), result(sweep, 2)])
    table, _ = read_results(out)
    assert table.column("cell").to_pylist() == [cell.key for cell in sweep.cells]
    assert set(table.column("status").to_pylist()) == {"done"}


def test_resume_refuses_the_results_of_another_sweep(tmp_path: Path) -> None:
    out = tmp_path / "results.parquet"
    first = make_sweep(tmp_path)
    ResultStore(out, first, resume=False).add([result(first, 0)])
    other = make_sweep(tmp_path, runs=11)
    with pytest.raises(SweepFileError, match="holds the results of another sweep"):
        ResultStore(out, other, resume=True)


@pytest.mark.parametrize(
    ("content", "message"),
    [(b"not parquet", "not a Parquet file"), (None, "not the results of a sweep")],
    ids=["garbage", "foreign-table"],
)
def test_resume_refuses_a_file_that_is_not_a_sweeps(
    tmp_path: Path, content: bytes | None, message: str
) -> None:
    out = tmp_path / "results.parquet"
    if content is None:
        pq.write_table(pa.table({"x": [1]}), out)
    else:
        out.write_bytes(content)
    with pytest.raises(SweepFileError, match=message):
        ResultStore(out, make_sweep(tmp_path), resume=True)


def test_a_write_cut_short_leaves_the_last_complete_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sweep = make_sweep(tmp_path)
    out = tmp_path / "results.parquet"
    store = ResultStore(out, sweep, resume=False)
    store.add([result(sweep, 0)])

    def write_half(table: pa.Table, handle: object) -> None:
        handle.write(b"PAR1 half a file")  # type: ignore[attr-defined]
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_store.pq, "write_table", write_half)
    with pytest.raises(KeyboardInterrupt):
        store.add([result(sweep, 1)])
    assert read_results(out)[0].column("cell").to_pylist() == [sweep.cells[0].key]
    assert [path.name for path in tmp_path.iterdir() if path.name.endswith(".tmp")] == []


def with_study_version(path: Path, version: int | None) -> None:
    """Rewrite a result file as another version wrote it: its metadata's study version set, or
    left out (None) as every file written before the version was recorded."""
    table = pq.read_table(path)
    metadata = json.loads(table.schema.metadata[METADATA_KEY])
    if version is None:
        metadata.pop("study_version", None)
    else:
        metadata["study_version"] = version
    pq.write_table(table.replace_schema_metadata({METADATA_KEY: json.dumps(metadata)}), path)


@pytest.mark.parametrize(
    ("version", "message"),
    [
        (
            None,
            "its 3 rows were made by an earlier version of the study (study version 1; this "
            f"auvloc's is {STUDY_VERSION}, whose cell keys or numbers differ): give --out "
            "another file, or remove it to start again",
        ),
        (
            STUDY_VERSION + 1,
            f"its 3 rows were made by a later version of the study (study version "
            f"{STUDY_VERSION + 1}; this auvloc's is {STUDY_VERSION}): resume it with that "
            "auvloc, or give --out another file",
        ),
    ],
    ids=["written-before-versions", "later-version"],
)
def test_resume_refuses_the_rows_of_another_study_version_and_leaves_the_file(
    tmp_path: Path, version: int | None, message: str
) -> None:
    """The same sweep's file, its rows made by another study: not completed with this one's."""
    sweep = make_sweep(tmp_path)
    out = tmp_path / "results.parquet"
    ResultStore(out, sweep, resume=False).add([result(sweep, index) for index in range(3)])
    with_study_version(out, version)
    before = out.read_bytes()
    with pytest.raises(SweepFileError) as refused:
        ResultStore(out, sweep, resume=True)
    assert str(refused.value) == f"{out}: {message}"
    assert out.read_bytes() == before


def test_the_metadata_says_which_sweep(tmp_path: Path) -> None:
    sweep = make_sweep(tmp_path)
    out = tmp_path / "results.parquet"
    ResultStore(out, sweep, resume=False).add([result(sweep, 0)])
    metadata = json.loads(pq.read_schema(out).metadata[METADATA_KEY])
    assert metadata["sweep"] == sweep.source
    assert metadata["study"] == sweep.study.model_dump()
    assert metadata["study_version"] == STUDY_VERSION == 2


def test_a_missing_directory_is_bad_input(tmp_path: Path) -> None:
    with pytest.raises(SweepFileError, match="no such directory"):
        ResultStore(tmp_path / "nowhere" / "results.parquet", make_sweep(tmp_path), resume=False)
