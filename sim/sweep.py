"""Parameter sweeps of the Monte Carlo study: the sweep file, its grid of cells, one cell's study.

A sweep file names a base scenario, axes (dotted scenario keys with lists of values) and the study
every cell runs. The grid is the product of the axes; each cell is the base scenario with one value
of every axis, validated by the scenario model itself, so that an axis may be any scenario key and
a bad value is reported as a scenario error would be, naming the key and the cell. Every cell is
checked before anything runs.

A cell's study is the Monte Carlo study of `mission-sim montecarlo` (:mod:`sim.montecarlo`), run in
the calling process: the formation `mission-planner plan` chooses for the cell's scenario (its
``[planner]`` table: ``planner.method`` is an axis like any other) against ``random_formations``
random formations, every one on the same noise draws. The cell's seed comes from the sweep's seed
and the cell's key alone, so its numbers do not depend on where or in which order it runs.

References
----------
README.md, "Parameter sweeps: mission-sim sweep".
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import (
    BaseModel,
    Field,
    ValidationError,
    model_validator,
)

from protocol.scenario import (
    KeyedError,
    Scenario,
    ScenarioError,
    Table,
    load_scenario,
    parse_scenario,
    read_toml,
    validation_problems,
    write_toml,
)
from protocol.scenarios import builtin_files, resolve_scenario
from sim.montecarlo import (
    Formation,
    FormationStats,
    random_formations,
    run_formation,
    study_from_scenario,
)
from sim.planner_call import planner_formation

__all__ = [
    "METRICS",
    "MIN_STUDY_VESSELS",
    "STUDY_VERSION",
    "Axis",
    "AxisValue",
    "Cell",
    "CellResult",
    "Marginal",
    "StudyTable",
    "Sweep",
    "SweepFile",
    "apply_axes",
    "base_scenario_path",
    "cell_key",
    "cell_seed",
    "load_sweep",
    "marginals",
    "run_cell",
    "validated_values",
]

AxisValue = bool | int | float | str
"""One value of an axis: a number, a string or a boolean (TOML's scalars but dates)."""

AXIS_KEY = r"^[a-z_]+(\.[a-z_]+)+$"
"""A dotted scenario key: ``noise.eta``, ``targets.depth`` (every target), ``vessels.count``."""

VESSEL_COUNT = "vessels.count"
"""The one axis that is not a scenario key: the fleet's size (see :func:`apply_axes`)."""

MIN_STUDY_VESSELS = 3
"""Static vessels fewer than three cannot fix a target without a mirror ambiguity."""

# The scenario keys the study reads: an axis on any other would give every cell the same numbers.
_STUDY_TABLES = ("noise.", "targets.", "planner.", "ekf.")
_STUDY_KEYS = ("sim.ping_interval", VESSEL_COUNT, "vessels.east", "vessels.north")

# Vessel keys a study never uses: links, and files named relative to the base scenario.
_LINK_KEYS = ("mavlink", "mavlink_zenoh", "signing_key")

STUDY_VERSION = 2
"""The version of the cells' keys, seeds and numbers, which a result file records and resumes only
at (:mod:`sim.sweep_store`). It must go up with every change that alters a cell's key
(:func:`cell_key`), its seed (:func:`cell_seed`) or its numbers (:func:`run_cell`: the study of
:mod:`sim.montecarlo`, the formation the planner gives the cell). A file that records none is of
version 1: every file written before the version was recorded (2026-12-25), its rows of any of
several studies, none told apart (the key ``noise.gamma=1`` became ``noise.gamma=1.0`` in 911b0ca;
the study honours ``[planner] max_range`` since 3f46a38)."""

MAX_PROBLEMS = 20
"""Problems listed for a sweep with bad cells; the rest are counted."""


class StudyTable(Table):
    """[study]: what every cell runs, as `mission-sim montecarlo` options of the same names."""

    runs: int = Field(default=200, ge=1)
    duration: float = Field(default=1000.0, gt=0.0)
    random_formations: int = Field(default=10, ge=0)
    seed: int = Field(default=0, ge=0)


class SweepFile(Table):
    """A whole sweep file: ``base`` scenario, ``[axes]`` and ``[study]``.

    Axes may be written as quoted keys (``"noise.eta" = [...]``) or as TOML dotted keys
    (``noise.eta = [...]``, which TOML reads as nested tables): both mean the same axis.
    """

    base: str = Field(min_length=1)
    axes: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(min_length=1)
    study: StudyTable = Field(default_factory=StudyTable)

    @model_validator(mode="before")
    @classmethod
    def _dotted_axes(cls, data: Any) -> Any:
        if isinstance(data, dict) and isinstance(data.get("axes"), dict):
            return {**data, "axes": _flatten(data["axes"])}
        return data

    @model_validator(mode="after")
    def _axes(self) -> SweepFile:
        for key, values in self.axes.items():
            _check_axis(key, values)
        return self


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables to dotted keys; any other value (the axes' lists) is a leaf. An axis given
    both ways (``noise.eta`` and ``"noise.eta"``: two keys to TOML) is refused, not one dropped."""
    flat: dict[str, Any] = {}
    for key, value in table.items():
        leaves = (
            _flatten(value, f"{prefix}{key}.")
            if isinstance(value, dict)
            else {f"{prefix}{key}": value}
        )
        for dotted, leaf in leaves.items():
            if dotted in flat:
                raise KeyedError(
                    f"axes.{dotted}", "given twice, as a dotted key and as a quoted one"
                )
            flat[dotted] = leaf
    return flat


def _check_axis(key: str, values: list[Any]) -> None:
    where = f"axes.{key}"
    if not re.match(AXIS_KEY, key):
        raise KeyedError(where, "an axis is a dotted scenario key, such as noise.eta")
    if not (key in _STUDY_KEYS or key.startswith(_STUDY_TABLES)):
        raise KeyedError(
            where,
            f"the Monte Carlo study does not read {key}: every cell would give the same numbers "
            "(it reads noise, targets, planner, ekf, sim.ping_interval, vessels.count, "
            "vessels.east and vessels.north)",
        )
    for index, value in enumerate(values):
        if not isinstance(value, AxisValue):
            raise KeyedError(f"{where}[{index}]", "a value is a number, a string or a boolean")
        if isinstance(value, float) and not math.isfinite(value):
            raise KeyedError(f"{where}[{index}]", "Input should be a finite number")
    if len({_kind(value) for value in values}) > 1:
        raise KeyedError(
            where, "the values of an axis are all numbers, all strings or all booleans"
        )
    for index, value in enumerate(values):
        if values.index(value) != index:
            raise KeyedError(f"{where}[{index}]", f"duplicate value {value!r}")
    if key == VESSEL_COUNT and not all(type(value) is int for value in values):
        raise KeyedError(where, "a vessel count is an integer")


def _kind(value: AxisValue) -> str:
    if isinstance(value, bool):
        return "boolean"
    return "string" if isinstance(value, str) else "number"


@dataclass(frozen=True)
class Axis:
    """One axis: a dotted key and its values, in the file's order."""

    key: str
    values: tuple[AxisValue, ...]

    @property
    def numeric(self) -> bool:
        """Whether the values are numbers (not strings, not booleans)."""
        return not any(isinstance(value, bool | str) for value in self.values)


@dataclass(frozen=True)
class Cell:
    """One point of the grid: its key, its value on every axis, its scenario and its seed."""

    key: str
    values: tuple[tuple[str, AxisValue], ...]
    scenario: Scenario
    seed: int


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file: where it came from, its axes, the study and every cell."""

    source: str
    base: Path
    axes: tuple[Axis, ...]
    study: StudyTable
    cells: tuple[Cell, ...]
    fingerprint: str
    """Of the base scenario, the study and the axes' keys: the results a file may be resumed with."""


def base_scenario_path(base: str, sweep_dir: Path) -> Path:
    """The scenario file a sweep's ``base`` names: a path relative to the sweep file's directory
    (or absolute) when it exists or has a directory part, else a built-in scenario's name
    (:func:`protocol.scenarios.resolve_scenario`), else that path, which then does not exist."""
    path = sweep_dir / Path(base).expanduser()
    if path.exists() or any(separator in base for separator in {"/", os.sep}):
        return path
    builtin = resolve_scenario(base)
    return builtin if builtin.is_file() else path


def cell_key(values: tuple[tuple[str, AxisValue], ...]) -> str:
    """``key=value,...`` in the axes' order, each value as JSON: 0.05, 4, "paper", true.

    The values are those the scenario holds (:func:`validated_values`), so that ``1`` and ``1.0``
    on a float key are one cell, ``noise.gamma=1.0``, with one seed.
    """
    return ",".join(f"{key}={json.dumps(value)}" for key, value in values)


def validated_values(
    scenario: Scenario, values: tuple[tuple[str, AxisValue], ...]
) -> tuple[tuple[str, AxisValue], ...]:
    """A cell's axis values as its validated scenario holds them: an integer on a float key is
    that float (``noise.gamma = 1`` is 1.0); anything else as written (strict validation changes
    no other value). ``vessels.count`` is the fleet's size, not a scenario key: as written."""
    return tuple(
        (key, float(value))
        if key != VESSEL_COUNT and type(value) is int and _holds_floats(scenario, key.split("."))
        else (key, value)
        for key, value in values
    )


def _holds_floats(node: Any, path: list[str]) -> bool:
    """Whether the key at ``path`` holds floats (in every entry of an array of tables)."""
    if isinstance(node, list):
        return bool(node) and all(_holds_floats(entry, path) for entry in node)
    if not path:
        return isinstance(node, float)
    return isinstance(node, BaseModel) and _holds_floats(getattr(node, path[0], None), path[1:])


def cell_seed(sweep_seed: int, key: str) -> int:
    """The seed of a cell's study: the first 63 bits of SHA-256 of the sweep's seed and the key.

    It depends on nothing else (not the cell's place in the grid, not the order cells run in), so
    a cell gives the same numbers wherever and whenever it runs.
    """
    digest = hashlib.sha256(f"{sweep_seed}\n{key}".encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1


def apply_axes(base: dict[str, Any], values: tuple[tuple[str, AxisValue], ...]) -> dict[str, Any]:
    """The scenario data (as read from TOML) of one cell: ``base`` with every axis value set.

    - ``vessels.count = n`` comes first: the first n vessels of the base, or the base's vessels and
      n - b more (see :func:`_added_vessels`); so that other ``vessels.*`` axes reach them all.
    - A key through an array of tables sets the key in every entry: ``targets.depth = 30`` puts
      every target at 30 m.
    - A missing table is created: ``planner.method`` on a base without [planner].
    - Link settings (``mavlink``, ``mavlink_zenoh``, ``signing_key``) are dropped: a study opens no
      link, and a key file named relative to the base may not exist where the cell runs.

    Raises KeyedError when a key goes through a value that is not a table.
    """
    data = copy.deepcopy(base)
    for key, value in sorted(values, key=lambda pair: pair[0] != VESSEL_COUNT):
        if key == VESSEL_COUNT:
            data["vessels"] = _resized_fleet(data.get("vessels", []), int(value))
        else:
            _set(data, key.split("."), value, key)
    for vessel in data.get("vessels", []):
        if isinstance(vessel, dict):
            for link_key in _LINK_KEYS:
                vessel.pop(link_key, None)
    return data


def _set(node: Any, path: list[str], value: AxisValue, key: str) -> None:
    if isinstance(node, list):
        for entry in node:
            _set(entry, path, value, key)
        return
    if not isinstance(node, dict):
        raise KeyedError(key, f"{key} goes through a value that is not a table")
    if len(path) == 1:
        node[path[0]] = value
    else:
        _set(node.setdefault(path[0], {}), path[1:], value, key)


def _resized_fleet(vessels: list[Any], count: int) -> list[Any]:
    fleet = [copy.deepcopy(vessel) for vessel in vessels[:count]]
    if count > len(fleet) and vessels and all(isinstance(v, dict) for v in vessels):
        fleet += _added_vessels(vessels, count - len(fleet))
    return fleet


def _added_vessels(vessels: list[dict[str, Any]], extra: int) -> list[dict[str, Any]]:
    """``extra`` vessels for a fleet larger than the base's: the documented rule.

    Each is a copy of the base's last vessel with the next free id ``asv{k}`` and system id, and
    starts on the circle around the base fleet's centroid at the fleet's mean distance from it
    (at least 10 m), in the middle of the widest gap of bearings, seen from the centroid, between
    the vessels already placed. The planner starts from these positions (the paper method only
    from them); the random formations do not depend on them.
    """
    starts = np.array([[float(v.get("east", 0.0)), float(v.get("north", 0.0))] for v in vessels])
    centre = starts.mean(axis=0)
    radius = max(float(np.mean(np.linalg.norm(starts - centre, axis=1))), 10.0)
    bearings = sorted(float(np.arctan2(n, e)) for e, n in starts - centre)
    ids = {str(v.get("id")) for v in vessels}
    sysids = {v.get("sysid") for v in vessels}
    added = []
    for _ in range(extra):
        following = [*bearings[1:], bearings[0] + 2 * math.pi]
        width, start = max((b - a, a) for a, b in zip(bearings, following, strict=True))
        bearing = math.remainder(start + width / 2.0, 2 * math.pi)
        bearings = sorted([*bearings, bearing])
        vessel_id = next(f"asv{k}" for k in itertools.count(1) if f"asv{k}" not in ids)
        sysid = next(k for k in itertools.count(1) if k not in sysids)
        ids.add(vessel_id)
        sysids.add(sysid)
        vessel = copy.deepcopy(vessels[-1])
        vessel.update(
            id=vessel_id,
            sysid=sysid,
            east=float(centre[0] + radius * math.cos(bearing)),
            north=float(centre[1] + radius * math.sin(bearing)),
        )
        added.append(vessel)
    return added


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file, its base scenario, and validate every cell; nothing runs.

    Raises ScenarioError naming the sweep file (or the base scenario) and each problem's key; a
    cell's problems name the cell: ``sweep.toml: cell (noise.eta=-1): noise.eta: Input should be
    greater than or equal to 0``. At most MAX_PROBLEMS are listed, then how many more.
    """
    source = str(path)
    try:
        sweep_file = SweepFile.model_validate(read_toml(path))
    except ValidationError as exc:
        raise ScenarioError(source, validation_problems(exc)) from None
    base_path = base_scenario_path(sweep_file.base, Path(path).parent)
    if not base_path.exists():
        names = ", ".join(builtin.name for builtin in builtin_files())
        message = f"no such file {str(base_path)!r}, nor a built-in scenario ({names})"
        raise ScenarioError(source, [("base", message)])
    base_scenario = load_scenario(base_path)  # the base's own problems, named by its file
    study = sweep_file.study
    base_data = read_toml(base_path)
    axes = tuple(Axis(key, tuple(values)) for key, values in sweep_file.axes.items())
    cells: list[Cell] = []
    problems: dict[tuple[str, str], list[str]] = {}  # the same problem in many cells: one line
    for combination in itertools.product(*(axis.values for axis in axes)):
        values = tuple(zip((axis.key for axis in axes), combination, strict=True))
        try:
            cells.append(_cell(base_data, values, study))
        except ScenarioError as exc:
            for problem in exc.problems:
                # Named as the valid cells are (an integer on a float key is 1.0): the base
                # holds the same kinds of value at the same keys.
                label = cell_key(validated_values(base_scenario, values))
                problems.setdefault(problem, []).append(label.replace(",", ", "))
    if problems:
        lines = [(f"{_cells_text(labels)}: {k}", m) for (k, m), labels in problems.items()]
        shown = lines[:MAX_PROBLEMS]
        if len(lines) > len(shown):
            shown.append(("cells", f"{len(lines) - len(shown)} more problems not listed"))
        raise ScenarioError(source, shown)
    fingerprint = hashlib.sha256(
        json.dumps(
            {"base": base_data, "study": study.model_dump(), "axes": [a.key for a in axes]},
            sort_keys=True,
            default=str,  # TOML dates
        ).encode()
    ).hexdigest()
    return Sweep(source, base_path, _validated_axes(axes, cells), study, tuple(cells), fingerprint)


def _validated_axes(axes: tuple[Axis, ...], cells: list[Cell]) -> tuple[Axis, ...]:
    """The axes with their values as the cells hold them (:func:`validated_values`); ``cells``
    are the whole grid, in the order of the product of the axes' values."""
    held: list[dict[AxisValue, AxisValue]] = [{} for _ in axes]
    for cell, combination in zip(
        cells, itertools.product(*(axis.values for axis in axes)), strict=True
    ):
        for index, ((_, value), written) in enumerate(zip(cell.values, combination, strict=True)):
            held[index].setdefault(written, value)
    return tuple(
        Axis(axis.key, tuple(held[index][value] for value in axis.values))
        for index, axis in enumerate(axes)
    )


def _cell(
    base: dict[str, Any], values: tuple[tuple[str, AxisValue], ...], study: StudyTable
) -> Cell:
    """The validated cell, or ScenarioError with the cell's problems (source: the cell's key as
    written in the sweep file)."""
    written = cell_key(values)
    try:
        data = apply_axes(base, values)
    except KeyedError as exc:
        raise ScenarioError(written, [(exc.key, exc.message)]) from None
    scenario = parse_scenario(data, source=written)
    values = validated_values(scenario, values)
    key = cell_key(values)
    if len(scenario.vessels) < MIN_STUDY_VESSELS:
        raise ScenarioError(
            key,
            [
                (
                    VESSEL_COUNT,
                    f"the Monte Carlo study needs at least {MIN_STUDY_VESSELS} vessels "
                    f"(ranges from {len(scenario.vessels)} static ones leave a mirror ambiguity)",
                )
            ],
        )
    seed = cell_seed(study.seed, key)
    try:
        study_from_scenario(
            scenario, runs=study.runs, duration_s=study.duration, seed=seed, source=key
        )
    except ValueError as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(key, [("study", str(exc))]) from None
    return Cell(key, values, scenario, seed)


def _cells_text(labels: list[str]) -> str:
    more = f" and {len(labels) - 1} more cells" if len(labels) > 1 else ""
    return f"cell ({labels[0]}){more}"


METRICS = (
    "planned_objective",
    "planned_mean_error",
    "planned_rmse",
    "planned_crlb_rmse",
    "planned_nees",
    "planned_nees_low",
    "planned_nees_high",
    "planned_nis",
    "planned_nis_low",
    "planned_nis_high",
    "random_count",
    "random_objective",
    "random_mean_error",
    "random_median_error",
    "random_rmse",
    "random_crlb_rmse",
    "random_nees",
    "planned_beats",
)
"""A cell's numbers, the same wherever it runs: the planned formation's (F, mean error, final RMSE,
posterior CRLB, NEES and NIS with their 95 % bounds, as `montecarlo --json` gives them), the random
formations' (mean F, the average and median of their mean errors, mean RMSE, CRLB and NEES), and how
many random formations the planned one beats on mean error."""


@dataclass(frozen=True)
class CellResult:
    """What one cell gave: its numbers (METRICS; empty when it failed), or the error, and times.

    ``elapsed_s`` is the whole cell, ``planner_s`` the planner's part; ``worker`` says where it ran.
    """

    key: str
    seed: int
    metrics: dict[str, float | int]
    error: str | None
    elapsed_s: float
    planner_s: float
    worker: str = ""

    @property
    def ok(self) -> bool:
        """Whether the cell ran to the end."""
        return self.error is None


def run_cell(cell: Cell, study: StudyTable) -> CellResult:
    """The cell's Monte Carlo study, here in this process; any failure is returned, not raised."""
    started = time.perf_counter()
    planner_s = 0.0
    try:
        monte_carlo = study_from_scenario(
            cell.scenario,
            runs=study.runs,
            duration_s=study.duration,
            seed=cell.seed,
            source=cell.key,
        )
        with tempfile.TemporaryDirectory(prefix="auvloc-cell-") as directory:
            scenario_path = Path(directory) / "cell.toml"
            write_toml(cell.scenario, scenario_path)
            planner_started = time.perf_counter()
            try:
                slots = planner_formation(scenario_path)
            finally:  # a planner that failed ran too: its time is the cell's planner_s
                planner_s = time.perf_counter() - planner_started
        random = random_formations(
            study.random_formations,
            len(cell.scenario.vessels),
            monte_carlo,
            area=cell.scenario.area_polygon,
            rng=monte_carlo.generator("formations"),
        )
        formations = [Formation("planned", slots), *random]
        stats = [run_formation(monte_carlo, formation) for formation in formations]
    except Exception as exc:  # a failing cell is a result: the sweep goes on
        message = str(exc).strip().replace("\n", "; ") or type(exc).__name__
        return CellResult(
            cell.key, cell.seed, {}, message, time.perf_counter() - started, planner_s
        )
    return CellResult(
        cell.key, cell.seed, _metrics(stats), None, time.perf_counter() - started, planner_s
    )


def _metrics(stats: list[FormationStats]) -> dict[str, float | int]:
    planned, random = stats[0], stats[1:]
    metrics = {
        "planned_objective": planned.objective,
        "planned_mean_error": planned.mean_error,
        "planned_rmse": planned.rmse,
        "planned_crlb_rmse": planned.crlb_rmse,
        "planned_nees": planned.nees,
        "planned_nees_low": planned.nees_bounds[0],
        "planned_nees_high": planned.nees_bounds[1],
        "planned_nis": planned.nis,
        "planned_nis_low": planned.nis_bounds[0],
        "planned_nis_high": planned.nis_bounds[1],
    }
    errors = np.array([s.mean_error for s in random])
    summaries = {
        "random_objective": np.mean([s.objective for s in random]) if random else math.nan,
        "random_mean_error": np.mean(errors) if random else math.nan,
        "random_median_error": np.median(errors) if random else math.nan,
        "random_rmse": np.mean([s.rmse for s in random]) if random else math.nan,
        "random_crlb_rmse": np.mean([s.crlb_rmse for s in random]) if random else math.nan,
        "random_nees": np.mean([s.nees for s in random]) if random else math.nan,
    }
    metrics.update({name: float(value) for name, value in summaries.items()})
    metrics.update(random_count=len(random), planned_beats=int(np.sum(errors > planned.mean_error)))
    return metrics


@dataclass(frozen=True)
class Marginal:
    """The cells done at one value of one axis, averaged over the other axes.

    ``planned_mean_error`` and ``random_mean_error`` (metres) are the means over those cells of the
    planned formation's mean error and of the random formations' average; ``error_ratio`` is the
    mean of their ratio, planned over random (the paper's 1.3077 / 1.6745 = 0.78).
    """

    axis: str
    value: AxisValue
    cells: int
    planned_mean_error: float
    random_mean_error: float
    error_ratio: float


def marginals(sweep: Sweep, rows: list[dict[str, Any]]) -> list[Marginal]:
    """The :class:`Marginal` of every value of every axis, from the result table's rows."""
    grid = {cell.key for cell in sweep.cells}
    done = [row for row in rows if row["status"] == "done" and row["cell"] in grid]
    result = []
    for axis in sweep.axes:
        for value in axis.values:
            at = [row for row in done if row[axis.key] == value]
            planned = np.array([row["planned_mean_error"] for row in at], dtype=float)
            random = np.array([row["random_mean_error"] for row in at], dtype=float)
            result.append(
                Marginal(
                    axis=axis.key,
                    value=value,
                    cells=len(at),
                    planned_mean_error=_mean(planned),
                    random_mean_error=_mean(random),
                    error_ratio=_mean(planned / random),
                )
            )
    return result


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if len(values) else math.nan
