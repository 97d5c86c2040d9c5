"""`mission-sim sweep`: read and check the sweep, run what is missing, then the summary and plots.

The command's options are declared in :mod:`sim.cli`; everything it does is here, so that the
heavy imports (Dask, pyarrow, matplotlib) happen only when a sweep runs.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import threading
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console
from rich.table import Table

from protocol.console import note, print_written, progress_console
from protocol.scenario import ScenarioError
from sim.sweep import Sweep, load_sweep, marginals

if TYPE_CHECKING:
    from sim.sweep_engine import SweepRun

__all__ = ["EXIT_CELLS_FAILED", "EXIT_INTERRUPTED", "SweepError", "print_summary", "run_sweep"]

EXIT_CELLS_FAILED = 1
"""Some cells failed (each recorded with its error), or some are still missing."""

EXIT_INTERRUPTED = 130
"""Stopped by Ctrl-C or SIGTERM: what was done is kept, --resume runs the rest (128 + SIGINT)."""

FAILURES_SHOWN = 10
"""Failed cells listed in the text summary (--json lists them all)."""


class SweepError(Exception):
    """The sweep cannot run: bad input (exit 2) or a cluster that cannot be had (exit 1)."""

    def __init__(self, message: str, *, bad_input: bool) -> None:
        super().__init__(message)
        self.bad_input = bad_input


@contextlib.contextmanager
def _sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM (a batch system's wall-time limit, `timeout`) stops the sweep as Ctrl-C does: the
    cells done kept and said, the summary printed (it ended with exit 143 and not a word)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_sweep(
    sweep_path: Path,
    *,
    scheduler: str | None,
    workers: int | None,
    out: Path | None,
    resume: bool,
    plot_dir: Path | None,
) -> tuple[dict[str, Any], int]:
    """Run the sweep file's missing cells; the summary and the exit code (0: every cell done).

    The summary holds the counts (cells, done, failed, missing, ran, done_before), whether it was
    interrupted, the axes, the study, ``by_axis`` (:func:`sim.sweep.marginals`) and the failures.
    """
    from sim.sweep_engine import ClusterError, dask_client, run_cells
    from sim.sweep_store import ResultStore, SweepFileError

    if scheduler is not None and workers is not None:
        raise SweepError(
            "--workers: an existing cluster (--scheduler) has its own workers", bad_input=True
        )
    try:
        sweep = load_sweep(sweep_path)
    except ScenarioError as exc:
        raise SweepError(str(exc), bad_input=True) from None
    out = out or sweep_path.with_suffix(".parquet")
    try:
        store = ResultStore(out, sweep, resume=resume)
    except SweepFileError as exc:
        raise SweepError(str(exc), bad_input=True) from None
    done_before = len(store.done & {cell.key for cell in sweep.cells})
    if resume:  # a resumed sweep off a terminal said nothing until its end, maybe hours later
        note(
            f"{out}: {done_before} of {len(sweep.cells)} cells done before; "
            f"{len(sweep.cells) - done_before} to run now"
        )
    outside = store.outside_grid
    if outside:
        note(
            f"{out}: {len(outside)} rows of cells not in this sweep's grid (the first: "
            f"{outside[0]}), kept in the file, left out of the summary"
        )
    run = None
    interrupted = False
    if done_before < len(sweep.cells):
        try:
            with dask_client(scheduler, workers) as client, _sigterm_as_ctrl_c():
                run = run_cells(client, sweep, store, console=progress_console())
        except ClusterError as exc:
            raise SweepError(str(exc), bad_input=False) from None
        except KeyboardInterrupt:  # while the cluster started: nothing ran
            interrupted = True
        interrupted = interrupted or (run is not None and run.interrupted)
    summary = _summary(sweep, store.rows(), out, run, done_before, interrupted)
    if plot_dir is not None and summary["done"] == 0:
        summary["figures"] = []
        note("--plot: no cell done, so no figure written (each would be empty)")
    elif plot_dir is not None:
        from sim.sweep_plot import plot_sweep  # matplotlib is slow to import: only when asked

        summary["figures"] = [str(path) for path in plot_sweep(sweep, store.rows(), plot_dir)]
    if run is not None and run.lost:
        note(
            f"the cluster lost {run.lost} cells before they finished (did its scheduler stop?); "
            "--resume runs them"
        )
    if interrupted:
        note(
            f"interrupted: {summary['done']} of {summary['cells']} cells done, kept in {out}; "
            "--resume runs the rest"
        )
        return summary, EXIT_INTERRUPTED
    return summary, 0 if summary["done"] == summary["cells"] else EXIT_CELLS_FAILED


def _summary(
    sweep: Sweep,
    rows: list[dict[str, Any]],
    out: Path,
    run: SweepRun | None,
    done_before: int,
    interrupted: bool,
) -> dict[str, Any]:
    grid = {cell.key for cell in sweep.cells}
    rows = [row for row in rows if row["cell"] in grid]
    failures = [{"cell": row["cell"], "error": row["error"]} for row in rows if row["error"]]
    done = sum(row["status"] == "done" for row in rows)
    by_axis: dict[str, list[dict[str, Any]]] = {axis.key: [] for axis in sweep.axes}
    for marginal in marginals(sweep, rows):
        entry = asdict(marginal)
        del entry["axis"]
        by_axis[marginal.axis].append(_with_reasons(entry, sweep.study.random_formations))
    return {
        "sweep": sweep.source,
        "base": str(sweep.base),
        "out": str(out),
        "cells": len(sweep.cells),
        "done": done,
        "failed": len(failures),
        "missing": len(sweep.cells) - len(rows),
        "ran": 0 if run is None else run.ran,
        "done_before": done_before,
        "interrupted": interrupted,
        "elapsed_s": 0.0 if run is None else run.elapsed_s,
        "axes": {axis.key: list(axis.values) for axis in sweep.axes},
        "study": sweep.study.model_dump(),
        "by_axis": by_axis,
        "failures": failures,
    }


NO_CELL_DONE = "no cell done at this value"
NO_RANDOM_FORMATIONS = "no random formations (study.random_formations = 0)"
_MEAN_ERRORS = ("planned_mean_error", "random_mean_error", "error_ratio")


def _with_reasons(entry: dict[str, Any], random_formations: int) -> dict[str, Any]:
    """A ``by_axis`` entry with each mean that has no value None and a ``{name}_reason`` beside
    it saying why (``--json`` said "not a finite number (nan)", the table "nan")."""
    for name in _MEAN_ERRORS:
        if math.isfinite(entry[name]):
            continue
        if entry["cells"] == 0:
            reason = NO_CELL_DONE
        elif random_formations == 0 and name != "planned_mean_error":
            reason = NO_RANDOM_FORMATIONS
        else:
            continue  # not known why: jsonout says which value it is
        entry[name] = None
        entry[f"{name}_reason"] = reason
    return entry


def _mean_text(entry: dict[str, Any], name: str, digits: int) -> str:
    """The table's cell of one mean: its value, or why it has none (said once in the row)."""
    value = entry[name]
    if value is not None:
        return f"{value:.{digits}f}"
    if entry[f"{name}_reason"] == NO_CELL_DONE:
        return "no cell done" if name == "planned_mean_error" else ""
    return "no random formations" if name == "random_mean_error" else ""


def print_summary(console: Console, summary: dict[str, Any]) -> None:
    """The summary for people: the mean errors by axis value, the failures, the counts."""
    table = Table(title="Mean error by axis (m), averaged over the other axes' cells done")
    for column in ("axis", "value", "cells", "planned", "random", "planned / random"):
        table.add_column(column, justify="left" if column in ("axis", "value") else "right")
    for axis, entries in summary["by_axis"].items():
        for entry in entries:
            table.add_row(
                axis,
                json.dumps(entry["value"]),
                str(entry["cells"]),
                _mean_text(entry, "planned_mean_error", 4),
                _mean_text(entry, "random_mean_error", 4),
                _mean_text(entry, "error_ratio", 3),
            )
    console.print(table)
    print_written(console, summary.get("figures", []))
    for failure in summary["failures"][:FAILURES_SHOWN]:
        console.print(f"failed: {failure['cell']}: {failure['error']}", markup=False)
    if len(summary["failures"]) > FAILURES_SHOWN:
        console.print(f"... and {len(summary['failures']) - FAILURES_SHOWN} more failed cells")
    console.print(
        f"{summary['cells']} cells: {summary['done']} done, {summary['failed']} failed, "
        f"{summary['missing']} not run; {summary['ran']} run now, {summary['done_before']} done "
        f"before; {summary['elapsed_s']:.1f} s; results in {summary['out']}",
        markup=False,
    )
