"""A sweep's results as one Parquet table (pyarrow), one row per cell, kept on disk as cells finish.

The file is rewritten whole after every batch of finished cells, into a temporary file beside it
that then replaces it (``os.replace``), so that whatever stops the sweep, a Ctrl-C, a kill, a crash,
leaves the last complete table: nothing done is lost and no row is ever half written. Rows are kept
by cell key, so a cell appears once however often it ran. The table's metadata records the sweep it
belongs to (its fingerprint: base scenario, study and axes' keys) and the study version its rows
were made by (:data:`sim.sweep.STUDY_VERSION`); only a file of the same sweep and version is
resumed.

Columns: ``cell`` (the key), one per axis (named by its dotted key), ``seed``, ``status``
("done" or "failed"), ``error``, the metrics (:data:`sim.sweep.METRICS`), ``elapsed_s``,
``planner_s`` and ``worker``.

References
----------
README.md, "Parameter sweeps: mission-sim sweep".
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from sim.sweep import METRICS, STUDY_VERSION, Axis, CellResult, Sweep

__all__ = ["METADATA_KEY", "ResultStore", "SweepFileError", "read_results"]

METADATA_KEY = b"auvloc.sweep"
_COUNTS = ("random_count", "planned_beats")
UNRECORDED_VERSION = 1
"""The study version of a file whose metadata records none: every file written before it was."""


class SweepFileError(ValueError):
    """A results file that cannot be used for this sweep (exit 2), the message naming the file."""


def _axis_type(axis: Axis) -> pa.DataType:
    if all(isinstance(value, bool) for value in axis.values):
        return pa.bool_()
    if all(isinstance(value, str) for value in axis.values):
        return pa.string()
    if all(type(value) is int for value in axis.values):
        return pa.int64()
    return pa.float64()


def _schema(sweep: Sweep) -> pa.Schema:
    fields = [pa.field("cell", pa.string(), nullable=False)]
    fields += [pa.field(axis.key, _axis_type(axis)) for axis in sweep.axes]
    fields += [
        pa.field("seed", pa.int64()),
        pa.field("status", pa.string()),
        pa.field("error", pa.string()),
    ]
    fields += [pa.field(name, pa.int64() if name in _COUNTS else pa.float64()) for name in METRICS]
    fields += [
        pa.field("elapsed_s", pa.float64()),
        pa.field("planner_s", pa.float64()),
        pa.field("worker", pa.string()),
    ]
    metadata = {
        "fingerprint": sweep.fingerprint,
        "study_version": STUDY_VERSION,
        "sweep": sweep.source,
        "base": str(sweep.base),
        "axes": {axis.key: list(axis.values) for axis in sweep.axes},
        "study": sweep.study.model_dump(),
    }
    return pa.schema(fields, metadata={METADATA_KEY: json.dumps(metadata).encode()})


def read_results(path: Path) -> tuple[pa.Table, dict[str, Any]]:
    """A results file's table and its sweep metadata; SweepFileError if it is not one."""
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise SweepFileError(f"{path}: no such file") from None
    except (OSError, pa.ArrowException) as exc:
        raise SweepFileError(f"{path}: not a Parquet file: {exc}") from None
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise SweepFileError(f"{path}: not the results of a sweep (no {METADATA_KEY.decode()})")
    return table, json.loads(raw)


class ResultStore:
    """The results of one sweep in the Parquet file ``path``, one row per cell key.

    ``resume=False`` refuses an existing file (nothing is overwritten); ``resume=True`` reads it,
    refuses one of another study version or written by another sweep, and keeps its rows:
    :attr:`done` are not run again, failed cells are, and their rows are replaced.
    """

    def __init__(self, path: Path, sweep: Sweep, *, resume: bool) -> None:
        self.path = path
        self._schema = _schema(sweep)
        self._order = {cell.key: index for index, cell in enumerate(sweep.cells)}
        self._values = {cell.key: dict(cell.values) for cell in sweep.cells}
        self._rows: dict[str, dict[str, Any]] = {}
        if path.exists():
            if not resume:
                raise SweepFileError(
                    f"{path}: exists; --resume to complete it, or another --out to start afresh"
                )
            table, metadata = read_results(path)
            version = metadata.get("study_version", UNRECORDED_VERSION)
            if version != STUDY_VERSION:  # first: another version may compute the fingerprint
                raise SweepFileError(_other_version(path, table.num_rows, version))
            if metadata.get("fingerprint") != sweep.fingerprint:
                raise SweepFileError(
                    f"{path}: holds the results of another sweep (its base scenario, [study] or "
                    "axes differ); --out another file"
                )
            self._rows = {row["cell"]: row for row in table.to_pylist()}
        elif not path.parent.is_dir():
            raise SweepFileError(f"{path}: no such directory {str(path.parent)!r}")

    @property
    def done(self) -> set[str]:
        """The keys of the cells that ran to the end."""
        return {key for key, row in self._rows.items() if row["status"] == "done"}

    @property
    def outside_grid(self) -> list[str]:
        """The keys of the rows of cells not in this sweep's grid (a value taken off an axis), in
        the file's order. They are kept in the file, and left out of the summary."""
        return [key for key in self._rows if key not in self._order]

    def rows(self) -> list[dict[str, Any]]:
        """Every row, in the grid's order (rows of cells not in this grid last)."""
        return sorted(self._rows.values(), key=lambda row: self._order.get(row["cell"], 1 << 62))

    def add(self, results: Iterable[CellResult]) -> None:
        """Record the results of cells of the sweep and rewrite the file; a row replaces its last."""
        added = False
        for result in results:
            self._rows[result.key] = _row(result, self._values[result.key])
            added = True
        if added:
            self._write()

    def _write(self) -> None:
        """Write the table to a temporary file beside ``path``, then put it in its place."""
        table = pa.Table.from_pylist(self.rows(), schema=self._schema)
        temporary = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            with temporary.open("wb") as handle:
                pq.write_table(table, handle)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(temporary, self.path)
        finally:
            temporary.unlink(missing_ok=True)


def _other_version(path: Path, rows: int, version: object) -> str:
    """Why a file of another study version is not resumed, and what to do instead: its rows'
    keys, seeds or numbers are not those this version gives (one study would hold two)."""
    made = f"its {rows} rows were" if rows != 1 else "its 1 row was"
    later = isinstance(version, int) and version > STUDY_VERSION
    versions = f"study version {version}; this auvloc's is {STUDY_VERSION}"
    if later:
        return (
            f"{path}: {made} made by a later version of the study ({versions}): resume it with "
            "that auvloc, or give --out another file"
        )
    return (
        f"{path}: {made} made by an earlier version of the study ({versions}, whose cell keys "
        "or numbers differ): give --out another file, or remove it to start again"
    )


def _row(result: CellResult, values: dict[str, Any]) -> dict[str, Any]:
    return {
        "cell": result.key,
        **values,
        "seed": result.seed,
        "status": "done" if result.ok else "failed",
        "error": result.error,
        **{name: result.metrics.get(name) for name in METRICS},
        "elapsed_s": result.elapsed_s,
        "planner_s": result.planner_s,
        "worker": result.worker,
    }
